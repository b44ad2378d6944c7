"""Results of a frame matched to its ground-truth instances (per class; several instances of a
class: Hungarian on translation distance). ``gts`` and ``dets``: sequences with ``name`` and
``T_cam_obj`` (4, 4), metres, camera frame."""
from __future__ import annotations

from typing import Optional

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["match_by_class", "false_detections"]


def false_detections(gts, dets) -> dict[str, int]:
    """Per object name, the results of a frame that no ground-truth instance takes: of a class
    the frame does not hold, or beyond the number of its instances."""
    out: dict[str, int] = {}
    for name in {d.name for d in dets}:
        extra = sum(d.name == name for d in dets) - sum(g.name == name for g in gts)
        if extra > 0:
            out[name] = extra
    return out


def match_by_class(gts, dets) -> list[Optional[np.ndarray]]:
    """Per GT detection, the same-class result pose (Hungarian on translation), else None."""
    out: list[Optional[np.ndarray]] = [None] * len(gts)
    for name in {g.name for g in gts}:
        gi = [i for i, g in enumerate(gts) if g.name == name]
        di = [j for j, d in enumerate(dets) if d.name == name]
        if not di:
            continue
        cost = np.array([[np.linalg.norm(gts[i].T_cam_obj[:3, 3] - dets[j].T_cam_obj[:3, 3]) for j in di] for i in gi])
        r, c = linear_sum_assignment(cost)
        for a, b in zip(r, c):
            out[gi[a]] = dets[di[b]].T_cam_obj
    return out
