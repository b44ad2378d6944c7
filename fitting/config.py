"""The depth fitting's configuration sections: the components' own (:class:`RefineConfig`,
:class:`VerifyConfig`) and the estimate stage's, with the defaults of pipeline/config.toml
(``estimate.icp_refine``, ``estimate.verify``). Metres, radians."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from configuration import Section

from .errors import ConfigError

__all__ = ["RefineConfig", "VerifyConfig", "EstimateRefineConfig", "EstimateVerifyConfig"]


class RefineConfig(Section, path="track.refine", error=ConfigError):
    """ICP refinement of an object pose against its visible model points (:mod:`fitting.refine`).
    Metres, radians."""
    enabled: bool = False
    voxel_size: float = Field(0.02, gt=0)
    max_correspondence: float = Field(0.03, gt=0)
    kernel: float = Field(0.01, gt=0)
    max_num_iterations: int = Field(100, ge=1)
    convergence_criterion: float = Field(1e-5, gt=0)
    max_num_threads: int = Field(1, ge=0)
    visibility: Literal["hpr", "zbuffer"] = "hpr"    # visible model points: hidden-point removal or a z-buffer (fitting.visibility)
    hpr_exponent: float = Field(2.5, gt=0)           # gamma of the hidden-point-removal radius R = max|p| * 10**gamma
    zbuffer_slack: float = Field(0.005, gt=0)        # metres: a point this far behind its z-buffer cell's nearest is still visible
    min_points: int = Field(30, ge=3)
    max_observed: int = 2000                         # observed points used (even subsample); 0 = all, else >= min_points
    max_points_per_voxel: int = 0                    # model points kept per voxel of the kiss-icp map (0 = all)
    min_improvement: float = Field(0.0, ge=0, lt=1)  # accepted when the median observed-to-model distance drops by this share ...
    max_correction_t: float = Field(0.05, gt=0)      # ... and the correction stays within these
    max_correction_rot: float = Field(0.5, gt=0)

    def __post_init__(self) -> None:
        self.check("max_observed", self.max_observed == 0 or self.max_observed >= self.min_points,
                   f"0 (all) or an integer >= min_points ({self.min_points})")


class VerifyConfig(Section, path="estimate.verify", error=ConfigError):
    """Pose hypothesis verification and principal-axis flip search (:mod:`fitting.verify`)."""
    enabled: bool = False
    axis_flips: bool = True
    recentre: bool = True
    tau: float = Field(0.01, gt=0, description="metres")   # depth agreement distance
    refine_top: int = Field(3, ge=1)                 # candidates ICP-refined after the cheap scoring
    tie_margin: float = Field(0.02, ge=0, lt=1)      # scores this close to the best tie; a tie goes to the nearest in rotation to the first (most confident)
    hold_margin: float = Field(0.05, ge=0, lt=1)     # the same about the previous frame's pose, itself a candidate (hysteresis; 0 = none, as estimate replicas need)
    colour: bool = True                              # coloured models: among twins within colour_margin of the kept pose, the best colour match wins ...
    colour_margin: float = Field(0.05, ge=0, lt=1)
    colour_min_gain: float = Field(0.05, ge=0, lt=2)   # ... by at least this NCC gain
    colour_weight: float = Field(0.0, ge=0)          # the margin widens by this times the NCC gain
    max_observed: int = 500                          # even subsample for scoring; 0 = all, else >= 10
    max_model_points: int = 1000                     # 0 = all, else >= 10
    coarse_tau: float = Field(0.0, ge=0, description="metres; 0 = off")   # too few fits at tau before ICP: the rest are ranked at this distance
    rounds: int = Field(1, ge=1)                     # flip searches, each about the best pose of the one before
    principal_below: float = Field(0.0, ge=0, le=1)  # best score below this: also search the 24 poses aligning the model's principal axes with the observed points' (0 = never)
    min_score: float = Field(0.0, ge=0, le=1)        # an object masked by the segmentation network whose best pose scores less is dropped: not reported
    max_brightness: float = Field(0.0, ge=0)         # ... and one whose textured model at its best pose is brighter or darker than the image by more than this ln-ratio (0 = off)
    min_support: float = Field(0.0, ge=0, le=1)      # ... and one of whose model points seen at its best pose (z-buffer of the model alone) less than this share fall inside its mask (0 = off)
    reject_memory: int = Field(0, ge=0)              # such a dropped region stays dropped, unsearched under any name, while a region overlaps it by reject_iou, for this many frames after its search (0 = search every frame)
    reject_iou: float = Field(0.7, gt=0, le=1)
    reject_memory_max: int = Field(0, ge=0)          # a region dropped again after its hold is held twice as long, up to this many frames (0 or <= reject_memory: never longer)
    reject_flat_m: float = Field(0.0, ge=0, description="metres; 0 = off")   # ... for reject_flat_frames while its region is this thin in its smallest extent (flat clutter: a keyboard, paper)
    reject_flat_frames: int = Field(10, ge=0)        # ... for this many frames (instead of reject_memory)
    flat_alternatives: bool = True                   # a region that thin whose object fits no pose is searched as the other objects it may be too
    confirm_new: bool = False                        # a region of the network's masks overlapping none of the last few segmented frames' regions is searched only once seen again (not on the first frame)
    scoring_device: str = Field("auto", pattern=r"^(auto|numpy|cpu|cuda(:[0-9]+)?)$")   # the candidate poses' depth scores: numpy, or torch on this device (fitting.torch_scores); auto: torch on the network's device when that is a GPU, else numpy

    def __post_init__(self) -> None:
        for n in ("max_observed", "max_model_points"):
            self.check(n, getattr(self, n) == 0 or getattr(self, n) >= 10, "0 (all) or an integer >= 10")


# The estimate stage's sections live here, not in the pipeline: the verification's worker processes
# unpickle them without importing the pipeline's configuration (0.75 s per worker).

class EstimateRefineConfig(RefineConfig, path="estimate.icp_refine", error=ConfigError):
    """The estimate stage's ICP of each network estimate (``estimate.icp_refine``), tuned on network
    estimates (models/ycbv/README.md)."""
    enabled: bool = True
    voxel_size: float = Field(0.01, gt=0)            # metres
    max_correspondence: float = Field(0.05, gt=0)    # metres (a second stage: half)
    kernel: float = Field(0.02, gt=0)
    max_num_iterations: int = Field(30, ge=1)
    max_observed: int = 500                          # observed points used (an even subsample)
    max_correction_t: float = Field(0.1, gt=0)       # metres; larger corrections are refused
    max_correction_rot: float = Field(1.0, gt=0)     # radians


class EstimateVerifyConfig(VerifyConfig, path="estimate.verify", error=ConfigError):
    """The estimate stage's verification search of the network's hypotheses (``estimate.verify``)."""
    enabled: bool = True
    refine_top: int = Field(2, ge=1)
    rounds: int = Field(2, ge=1)
    coarse_tau: float = Field(0.03, ge=0, description="metres; 0 = off")
    principal_below: float = Field(0.5, ge=0, le=1)
    colour_weight: float = Field(0.5, ge=0)
    min_score: float = Field(0.5, ge=0, le=1)
    max_brightness: float = Field(0.8, ge=0)
    min_support: float = Field(0.18, ge=0, le=1)
    reject_memory: int = Field(3, ge=0)
    reject_iou: float = Field(0.5, gt=0, le=1)       # the network renames and reshapes a region from frame to frame (the real 0000 bag: IoU 0.52-0.69 for one patch of clutter)
    reject_memory_max: int = Field(30, ge=0)
    confirm_new: bool = True                         # plain real bags: the patches of clutter seen once
    reject_flat_m: float = Field(0.015, ge=0, description="metres; 0 = off")   # flat clutter (a keyboard, paper: 5-13 mm in the real desks' smallest extent, the objects 25 mm and more) held under any name
    reject_flat_frames: int = Field(30, ge=0)        # (plain bags: no flat region was an object that fitted)
    flat_alternatives: bool = False
