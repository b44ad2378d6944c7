"""The ORACLE estimator: ground truth plus configured noise.

For tests and tracker benchmarks only — it reads the recording's ground truth, so its
output says nothing about a real estimator. Outputs are labelled ``oracle`` in the output
MCAP's metadata. Noise is drawn from a generator seeded by (seed, frame seq) so a run's
output does not depend on process layout or timing.

Noise model per visible object: translation N(0, σ_t²) per axis (metres); rotation by the
exponential of a rotation vector N(0, σ_R²) per axis; with probability ``outlier_rate``
instead an outlier: an offset of ``outlier_translation_m`` in a random direction and a
rotation of ``outlier_rotation_deg`` about a random axis.
"""
from __future__ import annotations

import numpy as np

from geometry.transforms import rotvec_to_matrix

from .config import OracleConfig

__all__ = ["OracleEstimator"]


class OracleEstimator:
    name = "oracle"

    def __init__(self, cfg: OracleConfig):
        self.cfg = cfg

    def estimate(self, seq: int, gt_objects: list[dict], visible: dict[str, int]) -> list[dict]:
        """``gt_objects``: [{name, T (16 floats, T_cam_obj)}]; ``visible``: name -> mask pixel count.

        Returns estimates [{name, T, confidence, n_points, outlier}] for visible objects.
        """
        c = self.cfg
        rng = np.random.default_rng([c.seed, int(seq)])
        out = []
        for o in gt_objects:
            draws = rng.normal(size=6), rng.random(), rng.normal(size=3), rng.normal(size=3)
            if o["name"] not in visible:
                continue
            T = np.asarray(o["T"], float).reshape(4, 4).copy()
            noise, u, d1, d2 = draws
            outlier = u < c.outlier_rate
            if outlier:
                d1 = d1 / max(np.linalg.norm(d1), 1e-12)
                d2 = d2 / max(np.linalg.norm(d2), 1e-12)
                dt = d1 * c.outlier_translation_m
                dR = rotvec_to_matrix(d2 * np.deg2rad(c.outlier_rotation_deg))
            else:
                dt = noise[:3] * c.translation_sigma_m
                dR = rotvec_to_matrix(noise[3:] * np.deg2rad(c.rotation_sigma_deg))
            T[:3, :3] = dR @ T[:3, :3]
            T[:3, 3] = T[:3, 3] + dt
            out.append({"name": o["name"], "T": [float(v) for v in T.ravel()], "confidence": 1.0,
                        "n_points": int(visible[o["name"]]), "outlier": bool(outlier)})
        return out
