"""Facts of the YCB-Video dataset that several rooms use: its 21 class names and which of them
count as symmetric for ADD(S) in each convention (one copy; no imports)."""
from __future__ import annotations

__all__ = ["CLASS_NAMES", "SYMMETRIC_POSECNN", "SYMMETRIC_BOP", "SYMMETRY_CONVENTIONS"]

#: The 21 objects in the order of YCB-Video's classes.txt (label value k is entry k - 1).
CLASS_NAMES = ("002_master_chef_can", "003_cracker_box", "004_sugar_box", "005_tomato_soup_can",
               "006_mustard_bottle", "007_tuna_fish_can", "008_pudding_box", "009_gelatin_box",
               "010_potted_meat_can", "011_banana", "019_pitcher_base", "021_bleach_cleanser", "024_bowl", "025_mug",
               "035_power_drill", "036_wood_block", "037_scissors", "040_large_marker", "051_large_clamp",
               "052_extra_large_clamp", "061_foam_brick")
#: Symmetric for ADD(S) in the PoseCNN / DenseFusion / CSA6D convention.
SYMMETRIC_POSECNN = ("024_bowl", "036_wood_block", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick")
#: The BOP convention counts these as symmetric too.
SYMMETRIC_BOP = SYMMETRIC_POSECNN + ("002_master_chef_can", "025_mug", "040_large_marker")
SYMMETRY_CONVENTIONS = {"posecnn": frozenset(SYMMETRIC_POSECNN), "densefusion": frozenset(SYMMETRIC_POSECNN),
                        "bop": frozenset(SYMMETRIC_BOP)}
