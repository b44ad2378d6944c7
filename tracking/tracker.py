"""Multi-object 6D pose tracker: association, track life cycle, one :class:`PoseFilter` per track.

Life cycle (per track)::

    detection not associated ──► TENTATIVE ──(n_init hits)──► CONFIRMED ◄──(hit)──┐
                                     │ miss (tentative_max_misses)   │ miss        │
                                     ▼                               ▼             │
                                  DELETED ◄──(max_misses misses)── COASTING ──────┘

* A coasting track runs on its prediction (covariance grows, so its gate widens); a detection
  within ``max_misses`` frames re-acquires it under the **same id**.
* After deletion a later detection of the object starts a **new** tentative track with a new id
  (ids are never reused).
* A detection marked ``supersedes`` (the estimator weighed it against the object's previous
  pose and turned away from it, e.g. to a box's other twin) that the gate keeps out **re-seeds**
  the nearest track of its class within ``reseed_distance_m``: same id, the filter restarted at
  it, instead of a second track of one object next to the first coasting on.

Association per class name: squared Mahalanobis distance ``y^T S^-1 y`` of each detection to each
track's prediction (symmetry-aligned), gated by ``gate_chi2``, solved with the Hungarian method
(``scipy.optimize.linear_sum_assignment``). Confirmed and coasting tracks are matched first,
tentative tracks get the remaining detections (an uncertain tentative track would otherwise win
over a confirmed one because its S is large). Unmatched detections start tentative tracks; so an
outlier rejected by the gate leaves the confirmed track untouched (it coasts one frame if that
was its only detection) and typically dies as a one-hit tentative track.

Frames: filters run in the world frame. A detection carries ``T_cam_obj`` (moved to the world
with the ``T_world_cam`` given to :meth:`Tracker.step`, identity if none) or ``T_world_obj``.
Outputs carry ``T_world_obj`` and, when ``T_world_cam`` was given, ``T_cam_obj``.
"""
from __future__ import annotations

import enum
import itertools
import logging
import math
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from .config import FilterConfig, TrackerConfig
from .errors import DetectionError, StampError
from geometry.lie import se3_inv
from .pose_filter import FilterRecord, Innovation, PoseFilter, SmoothedTrack, check_pose, smooth_track
from .symmetry import ObjectSymmetry, SymmetryTable

__all__ = ["TrackStatus", "Detection", "TrackState", "Tracker", "MatchKind"]

log = logging.getLogger(__name__)


class TrackStatus(str, enum.Enum):
    TENTATIVE = "tentative"
    CONFIRMED = "confirmed"
    COASTING = "coasting"
    DELETED = "deleted"


class MatchKind(str, enum.Enum):
    """What one detection did in the last :meth:`Tracker.step`."""
    UPDATED = "updated"   # associated to an existing track and accepted by its filter
    NEW = "new"           # started a new tentative track (not associated, or gated out)
    RESEEDED = "reseeded"  # a superseding detection restarted the filter of the track it replaces


@dataclass(frozen=True)
class Detection:
    """One object pose estimate.

    name: object class name. Exactly one of ``T_cam_obj`` / ``T_world_obj`` (4, 4), metres.
    confidence: estimator confidence (> 0; scales the measurement noise). stamp_ns: integer ns.
    covariance: optional (6, 6) measurement covariance of the right perturbation [dtheta (rad),
    dp (m)] (the order of ``TrackState.covariance``); symmetric positive definite, it replaces the
    configured measurement noise for this detection.
    supersedes: the estimator weighed this pose against the object's pose of the previous frame
    and chose it (e.g. the verification turned a box to its other, better-fitting twin): if the
    gate rejects it, it re-seeds the nearest track of its class within
    ``TrackerConfig.reseed_distance_m`` instead of starting a second track of the same object.
    confirms: the estimator vouches for this pose (e.g. its fit to the depth passed a threshold):
    a new track it starts is confirmed at once (live use, where no frame can wait).
    """
    name: str
    T_cam_obj: Optional[np.ndarray] = None
    confidence: float = 1.0
    stamp_ns: int = 0
    T_world_obj: Optional[np.ndarray] = None
    covariance: Optional[np.ndarray] = None
    supersedes: bool = False
    confirms: bool = False

    def __post_init__(self):
        if (self.T_cam_obj is None) == (self.T_world_obj is None):
            raise DetectionError(f"detection {self.name!r}: give exactly one of T_cam_obj, T_world_obj")
        if self.T_cam_obj is not None:
            object.__setattr__(self, "T_cam_obj", check_pose(self.T_cam_obj, f"detection {self.name!r} T_cam_obj"))
        else:
            object.__setattr__(self, "T_world_obj", check_pose(self.T_world_obj, f"detection {self.name!r} T_world_obj"))
        c = float(self.confidence)
        if not math.isfinite(c) or c < 0:
            raise DetectionError(f"detection {self.name!r}: confidence {self.confidence!r} must be finite and >= 0")
        if self.covariance is not None:
            R = np.asarray(self.covariance, float)
            if R.shape != (6, 6) or not np.all(np.isfinite(R)) or not np.allclose(R, R.T, rtol=1e-6, atol=1e-12):
                raise DetectionError(f"detection {self.name!r}: covariance must be a finite symmetric 6x6 matrix "
                                     f"(got shape {R.shape})")
            try:
                np.linalg.cholesky(R)
            except np.linalg.LinAlgError:
                raise DetectionError(f"detection {self.name!r}: covariance is not positive definite") from None
            object.__setattr__(self, "covariance", R)

    def in_world(self, T_world_cam: Optional[np.ndarray]) -> np.ndarray:
        """The detected pose T_world_obj (4, 4)."""
        if self.T_world_obj is not None:
            return self.T_world_obj
        return self.T_cam_obj if T_world_cam is None else T_world_cam @ self.T_cam_obj


@dataclass
class TrackState:
    """Output state of one track at ``stamp_ns``.

    T_world_obj: (4, 4) metres; covariance: (6, 6) of the right perturbation [dtheta (rad),
    dp (m)] (also valid for T_cam_obj); covariance_full: (12, 12) with [domega (rad/s), dv (m/s)];
    velocity: (6,) body twist [omega (rad/s), v (m/s)]; T_cam_obj: (4, 4) when the camera pose was
    given to the step, else None; updated: whether a detection was accepted at this stamp.
    """
    track_id: int
    name: str
    status: TrackStatus
    T_world_obj: np.ndarray
    covariance: np.ndarray
    covariance_full: np.ndarray
    velocity: np.ndarray
    stamp_ns: int
    hits: int
    misses: int
    updated: bool = False
    confidence: float = float("nan")
    T_cam_obj: Optional[np.ndarray] = None

    @property
    def T(self) -> np.ndarray:
        """Alias of ``T_world_obj``."""
        return self.T_world_obj


@dataclass
class _Track:
    track_id: int
    name: str
    filter: PoseFilter
    status: TrackStatus
    hits: int = 1
    misses: int = 0
    updated: bool = True
    confidence: float = 1.0


class Tracker:
    """Tracks several objects (and several instances per class) over time.

    Args:
        config: life cycle and association settings.
        filter_config: per-track filter settings.
        symmetries: per class name: :class:`ObjectSymmetry`, (K, 4, 4) transforms or catalogue dict
            (a :class:`~tracking.symmetry.SymmetryTable` is kept as it is: made on first use).
        diameters: per class name the object's diameter (metres), for ``occupied_fraction``.
    """

    def __init__(self, config: TrackerConfig = TrackerConfig(), filter_config: FilterConfig = FilterConfig(),
                 symmetries: Optional[Mapping[str, object]] = None, diameters: Optional[Mapping[str, float]] = None):
        self.config = config
        self.diameters = dict(diameters or {})
        self.filter_config = filter_config
        src = symmetries or {}
        self.symmetries: Mapping[str, ObjectSymmetry] = (
            src if isinstance(src, SymmetryTable) else SymmetryTable(src, lambda k: src[k]))
        self._tracks: list[_Track] = []
        self._ids = itertools.count(1)
        self._stamp: Optional[int] = None
        self._finished: dict[int, list[FilterRecord]] = {}
        self.last_matches: list[tuple[int, MatchKind]] = []
        self.last_deleted: list[TrackState] = []

    # --- main step --------------------------------------------------------------------------
    def step(self, detections: Sequence[Detection], stamp_ns: Optional[int] = None,
             T_world_cam: Optional[np.ndarray] = None) -> list[TrackState]:
        """Process one frame: predict, associate, update, manage the life cycle.

        Args:
            detections: this frame's detections (any classes).
            stamp_ns: frame stamp (integer ns); default the largest detection stamp.
            T_world_cam: (4, 4) camera pose for detections given as ``T_cam_obj``; identity if None.
        Returns:
            States of live tracks (confirmed and coasting; tentative too with ``report_tentative``).
            ``last_matches`` gives (track_id, MatchKind) per detection in input order.
        """
        if stamp_ns is None:
            if not detections:
                raise StampError("Tracker.step: no detections and no stamp_ns")
            stamp_ns = max(d.stamp_ns for d in detections)
        stamp_ns = int(stamp_ns)
        if self._stamp is not None and stamp_ns < self._stamp:
            raise StampError(f"stamp {stamp_ns} ns is before the previous step's {self._stamp} ns")
        self._stamp = stamp_ns
        if T_world_cam is not None:
            T_world_cam = check_pose(T_world_cam, "T_world_cam")
        for t in self._tracks:
            t.filter.predict(stamp_ns)
            t.updated = False
        Z = [d.in_world(T_world_cam) for d in detections]
        matches: list[Optional[tuple[int, MatchKind]]] = [None] * len(detections)
        by_name: dict[str, list[int]] = {}
        for i, d in enumerate(detections):
            by_name.setdefault(d.name, []).append(i)
        for name, det_idx in by_name.items():
            tracks = [t for t in self._tracks if t.name == name]
            primary = [t for t in tracks if t.status != TrackStatus.TENTATIVE]
            secondary = [t for t in tracks if t.status == TrackStatus.TENTATIVE]
            remaining = list(det_idx)
            for group in (primary, secondary):
                if not group or not remaining:
                    continue
                remaining = self._associate(group, remaining, detections, Z, matches)
                # a superseding detection the gate kept out re-seeds a track of this group (the
                # confirmed ones before any tentative duplicate)
                for i in [i for i in remaining if detections[i].supersedes]:
                    t = self._reseed_target(group, Z[i])
                    if t is not None:
                        self._reseed(t, detections[i], Z[i], stamp_ns)
                        matches[i] = (t.track_id, MatchKind.RESEEDED)
                        remaining.remove(i)
        new_tracks = []
        for i, d in enumerate(detections):
            if matches[i] is None:
                t = self._new_track(d, Z[i], stamp_ns)
                new_tracks.append(t)
                matches[i] = (t.track_id, MatchKind.NEW)
        self.last_matches = matches  # type: ignore[assignment]
        self._manage(new_tracks)
        self._tracks.extend(new_tracks)
        self._limit_per_class()
        self._vacate_occupied()
        return self.states(T_world_cam)

    def _associate(self, group: list[_Track], det_idx: list[int], detections, Z, matches) -> list[int]:
        gate = self.config.gate_chi2
        cost = np.full((len(group), len(det_idx)), np.inf)
        inns: dict[tuple[int, int], Innovation] = {}
        for a, t in enumerate(group):
            for b, i in enumerate(det_idx):
                inn = t.filter.innovation(Z[i], detections[i].confidence, detections[i].covariance)
                if inn.d2 <= gate:
                    cost[a, b] = inn.d2
                    inns[a, b] = inn
        finite = np.isfinite(cost)
        if not finite.any():
            return det_idx
        big = 10.0 * (gate + 1.0) * cost.size
        rows, cols = linear_sum_assignment(np.where(finite, cost, big))
        used = set()
        for a, b in zip(rows, cols):
            if not finite[a, b]:
                continue
            t, i = group[a], det_idx[b]
            ok, _ = t.filter.update(Z[i], detections[i].confidence, innovation=inns[a, b])
            if not ok:
                continue          # the filter's own gate is tighter than the association gate
            self._hit(t, detections[i].confidence)
            matches[i] = (t.track_id, MatchKind.UPDATED)
            used.add(i)
        return [i for i in det_idx if i not in used]

    def _hit(self, t: _Track, confidence: float) -> None:
        """A detection was taken by ``t``: a hit; coasting or (after n_init hits) tentative -> confirmed."""
        t.updated, t.misses, t.confidence = True, 0, float(confidence)
        t.hits += 1
        if t.status == TrackStatus.COASTING or (t.status == TrackStatus.TENTATIVE and t.hits >= self.config.n_init):
            t.status = TrackStatus.CONFIRMED

    def _reseed_target(self, group: list[_Track], Z: np.ndarray) -> Optional[_Track]:
        """The track of ``group`` (one class) not updated this step whose predicted position is
        nearest to the detected pose Z, if within ``reseed_distance_m``."""
        best, best_d = None, self.config.reseed_distance_m
        for t in group:
            if t.updated:
                continue
            dist = float(np.linalg.norm(t.filter.T[:3, 3] - Z[:3, 3]))
            if dist <= best_d:
                best, best_d = t, dist
        return best

    def _reseed(self, t: _Track, d: Detection, Z: np.ndarray, stamp_ns: int) -> None:
        """Restart ``t``'s filter at the detection (same id, a hit; the smoother starts a new segment)."""
        t.filter.restart(Z, stamp_ns, d.confidence)
        self._hit(t, d.confidence)
        log.debug("track %d (%s) re-seeded by a superseding detection", t.track_id, t.name)

    def _new_track(self, d: Detection, Z: np.ndarray, stamp_ns: int) -> _Track:
        f = PoseFilter(self.filter_config, Z, stamp_ns, d.confidence, self.symmetries.get(d.name),
                       record=self.config.keep_history, max_history=self.config.max_history)
        cc = self.config.confirm_confidence
        sure = d.confirms or (cc > 0 and d.confidence >= cc)
        status = TrackStatus.CONFIRMED if self.config.n_init <= 1 or sure else TrackStatus.TENTATIVE
        return _Track(next(self._ids), d.name, f, status, confidence=float(d.confidence))

    def _manage(self, new_tracks: list[_Track]) -> None:
        keep, self.last_deleted = [], []
        for t in self._tracks:
            if not t.updated:
                t.misses += 1
                if t.status == TrackStatus.CONFIRMED:
                    t.status = TrackStatus.COASTING
                limit = self.config.tentative_max_misses if t.status == TrackStatus.TENTATIVE else self.config.max_misses
                if t.misses >= limit:
                    self._delete(t, f"after {t.misses} misses")
                    continue
            keep.append(t)
        self._tracks = keep

    def _limit_per_class(self) -> None:
        """``max_per_class``: of more confirmed and coasting tracks of a class than that (a track
        started by an estimate its track's gate kept out, beside the one coasting), the ones
        measured least recently (most misses, then fewest hits) are deleted."""
        n = self.config.max_per_class
        if n <= 0:
            return
        by_name: dict[str, list[_Track]] = {}
        for t in self._tracks:
            if t.status != TrackStatus.TENTATIVE:
                by_name.setdefault(t.name, []).append(t)
        extra = set()
        for ts in by_name.values():
            if len(ts) > n:
                ts.sort(key=lambda t: (t.misses, -t.hits, t.track_id))
                extra.update(t.track_id for t in ts[n:])
        for t in self._tracks:
            if t.track_id in extra:
                self._delete(t, f"beyond max_per_class = {n}")
        self._tracks = [t for t in self._tracks if t.track_id not in extra]

    def _vacate_occupied(self) -> None:
        """``occupied_fraction``: a confirmed or coasting track not measured in this step whose
        predicted centre lies within that fraction of the smaller of the two diameters of a
        confirmed track of another class measured in it is deleted: two objects do not share one
        place, and the one measured now explains it (a false object found first on a real one's
        place coasts on it once the real one is found). Classes without a diameter are left alone."""
        f = self.config.occupied_fraction
        if f <= 0 or not self.diameters:
            return
        measured = [t for t in self._tracks if t.updated and t.status == TrackStatus.CONFIRMED and t.name in self.diameters]
        gone = set()
        for t in self._tracks:
            if t.updated or t.status == TrackStatus.TENTATIVE or t.name not in self.diameters:
                continue
            for m in measured:
                if m.name == t.name:
                    continue
                reach = f * min(self.diameters[t.name], self.diameters[m.name])
                if float(np.linalg.norm(t.filter.T[:3, 3] - m.filter.T[:3, 3])) < reach:
                    self._delete(t, f"its place is taken by track {m.track_id} ({m.name})")
                    gone.add(t.track_id)
                    break
        if gone:
            self._tracks = [t for t in self._tracks if t.track_id not in gone]

    def _delete(self, t: _Track, why: str) -> None:
        t.status = TrackStatus.DELETED
        self.last_deleted.append(self._state(t, None))
        if self.config.keep_history:
            self._finished[t.track_id] = t.filter.history
        log.debug("track %d (%s) deleted %s", t.track_id, t.name, why)

    # --- outputs ----------------------------------------------------------------------------
    def _state(self, t: _Track, T_world_cam: Optional[np.ndarray]) -> TrackState:
        f = t.filter
        T = f.T
        P = f.P
        return TrackState(t.track_id, t.name, t.status, T, P[:6, :6].copy(), P, f.velocity, f.stamp_ns,
                          t.hits, t.misses, t.updated, t.confidence,
                          None if T_world_cam is None else se3_inv(T_world_cam) @ T)

    def states(self, T_world_cam: Optional[np.ndarray] = None, include_tentative: Optional[bool] = None) -> list[TrackState]:
        """Current states of live tracks (tentative ones with ``include_tentative``)."""
        inc = self.config.report_tentative if include_tentative is None else include_tentative
        return [self._state(t, T_world_cam) for t in self._tracks
                if inc or t.status != TrackStatus.TENTATIVE]

    def predictions(self, dt: float, T_world_cam: Optional[np.ndarray] = None) -> list[tuple[int, str, np.ndarray]]:
        """(track id, name, T_cam_obj (4, 4)) of each confirmed track, and each coasting one (a
        confirmed track that missed its last measurements), ``dt`` seconds ahead under its motion
        model, in the camera frame ``T_world_cam`` (the camera's motion over ``dt`` is unknown
        here: it is taken as still; None: world = camera). Coasting tracks come after the
        confirmed ones, so a name with both is predicted by its confirmed track first."""
        T_cam_world = np.eye(4) if T_world_cam is None else se3_inv(T_world_cam)
        order = [t for t in self._tracks if t.status == TrackStatus.CONFIRMED]
        order += [t for t in self._tracks if t.status == TrackStatus.COASTING]
        return [(t.track_id, t.name, T_cam_world @ t.filter.predicted_pose(dt)) for t in order]

    @property
    def track_ids(self) -> list[int]:
        """Ids of live tracks (all statuses but deleted)."""
        return [t.track_id for t in self._tracks]

    def history(self, track_id: int) -> list[FilterRecord]:
        """Recorded filter steps of a live or deleted track (needs ``keep_history``)."""
        for t in self._tracks:
            if t.track_id == track_id:
                return t.filter.history
        if track_id in self._finished:
            return self._finished[track_id]
        raise KeyError(f"no history for track {track_id} (unknown id or keep_history off)")

    def forget_finished(self) -> None:
        """Drop the recorded histories of deleted tracks (a long run that smooths only live tracks)."""
        self._finished.clear()

    def smooth(self, track_id: int) -> SmoothedTrack:
        """Offline RTS-smoothed trajectory of one track (see :func:`tracking.pose_filter.smooth_track`)."""
        return smooth_track(self.history(track_id))
