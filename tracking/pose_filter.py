"""Error-state constant-velocity Kalman filter for one 6D pose on SE(3), and its RTS smoother.

The parts apart: the motion models (:mod:`tracking.motion`), the measurement noise and its
adaptation (:mod:`tracking.noise`), the rest mode's IMM (:mod:`tracking.imm`); this module holds
the filter that composes them, its records and the smoother.

Model
-----
Nominal state (outside the Kalman filter): pose ``T_world_obj`` (4, 4) and body-frame twist
``xi = [omega (rad/s), v (m/s)]`` (6,). Constant velocity: ``T_k+1 = T_k Exp(xi dt)``.

Error state (filterpy ``KalmanFilter``, dim_x = 12, dim_z = 6): ``dx = [dtheta, dp, domega, dv]``
with ``T = T_nom Exp([dtheta, dp])`` (right, body-frame perturbation) and ``xi = xi_nom + [domega,
dv]``. Linearised propagation::

    F = [[Ad(Exp(xi dt))^-1, J_r(xi dt) dt],
         [0,                 I           ]]

White acceleration process noise per axis, separately for rotation (``sigma_acc_rot``) and
translation (``sigma_acc_trans``): ``Q = sigma^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]``.

Measurement: a pose ``Z = T_world_obj`` (the detector's, moved to the world frame). For a
symmetric object ``Z`` is first replaced by its symmetry-equivalent closest to the prediction
(Mahalanobis distance with S^-1). Innovation on the manifold ``y = Log(T_pred^-1 Z)`` (6,),
``H = [I_6, 0]``, ``S = H P H^T + R``. Gate: reject when ``y^T S^-1 y > gate_chi2`` (done before
the update: filterpy's own ``mahalanobis`` is only available after it). Update in Joseph form,
then injection ``T <- T Exp(dx[:6])``, ``xi <- xi + dx[6:]`` and reset ``dx = 0``. (The reset
Jacobian ``I - hat(dtheta)/2`` is taken as identity, a second-order effect at these step sizes.)

Measurement noise R = diag(sigma_rot^2 I3, sigma_t^2 I3) * s(c)^2 with ``s(c) = clamp(c_ref / c,
scale_min, scale_max)`` (``noise_model = inverse``), following the expected error ~ w / c of a
confidence-trained estimator; ``constant`` ignores the confidence. ``adaptive`` (innovation-based,
covariance matching): R = ``inverse``'s R(c) with its rotation and translation blocks times
factors k^2 learned per track: each accepted measurement moves k^2 towards
``mean(y_i^2) / mean(R(c)_ii)`` over the block's 3 axes by ``adapt_rate`` (clamped to
[adapt_min^2, adapt_max^2]). The confidences still weigh measurements against each other, while
the noise level is the one the estimates actually show, whatever their confidences claim. The
innovation's variance is R + the predicted covariance, so k^2 comes out a little high (more
smoothing); subtracting the prediction's share, as Mehra's estimator does, let k^2 collapse
after a few lucky frames and gated good measurements in the tests.

Because the perturbation is on the right (object frame), the 6x6 pose covariance applies
unchanged to ``T_cam_obj = T_cam_world T_world_obj`` (camera-pose uncertainty not included).

Smoother: :func:`smooth_track` runs Rauch-Tung-Striebel on the error state, linearised about the
*filtered* nominal trajectory: the smoothed state at k+1 is expressed as a tangent vector at the
predicted nominal ``e = [Log(T_k+1|k^-1 T^s_k+1), xi^s_k+1 - xi_k+1|k]``, the gain
``C = P_k|k F^T P_k+1|k^-1`` maps it to a correction at k which is injected into the filtered
nominal. Covariances use the standard RTS recursion, ignoring the (small) change of tangent space
between the predicted and smoothed nominal.

Decoupled model (``motion_model = "decoupled"``): the nominal twist is [omega (body, rad/s),
v (world, m/s)], ``R_k+1 = R_k Exp(omega dt)``, ``p_k+1 = p_k + v dt``: a spinning object
travels in a straight line instead of a screw. Same error state (dv in the world frame)::

    F = [[Exp(-omega dt), 0,              J_r(omega dt) dt, 0              ],
         [0,              Exp(-omega dt), 0,                R_k+1^T dt     ],
         [0,              0,              I,                0              ],
         [0,              0,              0,                I              ]]

with the translation block of Q rotated accordingly (Q_pv = q dt^2/2 R_k+1^T).

Rest mode (``rest_mode = true``): an interacting multiple model (IMM; Bar-Shalom, Li and
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, ch. 11) of the
constant-velocity model above ("moving"), one "at rest" (pose held, velocity 0, its process
noise ``rest_sigma_scale`` times the moving one's) and, with ``steady_sigma_scale`` > 0 (the
default), a third between them: constant velocity with that fraction of the moving model's
process noise ("steady", an object sliding or carried evenly). Each step a model switches to each
other with probability ``rest_switch_prob / (M - 1)``. All share the nominal state; each keeps its
own error-state mean (an offset from the nominal, 12,) and covariance. Per step: mixing (each
model starts from the probability-weighted blend of all), prediction per model, the combination
(mean and spread) into P, about which the nominal is re-centred; the update runs per model, the
probabilities follow the likelihoods N(y - d_j; 0, S_j), and the combination is injected. The
gate takes a measurement plausible under any model (the smallest d^2); the adaptive noise learns
from the moving model's innovation. For objects at rest in the world frame (YCB-Video: a moving
camera over a still table) the rest model wins and holds the pose still; for a moving object a
moving one does and nothing lags. With only the rest and moving models (``steady_sigma_scale =
0``, the stop before), the rest model's pose-only prediction beat the moving model's, uncertain
in all six velocities, on every frame of a slow or newly started motion: an object picked up was
held back (16 mm behind at 66 mm/s with 2 mm noise and an exactly measured rotation) or lost (at
1 m/s reached within 0.3 s); the steady model, certain of its velocity once it has seen it, takes
such motions from the rest model (``tests/test_tracking_filter.py``, ``python -m benchmarks
tracking``). The smoother runs with the moving model's transition (with the combination's mean
transition the smoothed velocity decayed across a gap: 26 mm off in the middle of a 10-frame
gap, 3 mm now). Rest mode always takes the numpy path (not ``use_filterpy_update``).
``adapt_warmup``: the learned noise factors average the first measurements evenly (weight
1/(n+1)), then forget at ``adapt_rate``; the confidences' scale is learned within a few frames
instead of a few dozen. While they average evenly (from the second innovation on), the track
is filtered again from its first measurement with them (its steps since the (re)start are kept
until the warm-up ends): the covariance built with the first measurements' R(c), centimetres
where the estimates are within millimetres, made the first frames of a track follow each new
measurement. Scaling that covariance by the learned factors instead (the velocity's too) left a
moving object's velocity far less uncertain than its prior and the measurements say, and the
track lagging.

Two numerically identical paths: by default predict/update run as explicit 12x12 numpy on P, F, Q,
R, H held in :class:`FilterMatrices`; ``use_filterpy_update = true`` holds them in filterpy's
``KalmanFilter`` and calls its ``predict`` / ``update`` (about 3x slower; filterpy, with the
scipy.stats it imports, is loaded only then: 0.7 s of a track process's start-up).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from .config import FilterConfig, MotionModel
from .errors import DetectionError, StampError
from .imm import ModeMixture
from geometry.lie import se3_exp, se3_inv, se3_log
from geometry.transforms import check_rigid
from .motion import decoupled_process_noise, motion, process_noise, transition
from .noise import NoiseAdaptation
from .symmetry import ObjectSymmetry, as_symmetry

__all__ = ["PoseFilter", "Innovation", "FilterRecord", "SmoothedTrack", "smooth_track", "check_pose"]

_H = np.hstack([np.eye(6), np.zeros((6, 6))])
_I12 = np.eye(12)


class FilterMatrices:
    """The error state's matrices, the attributes of filterpy's ``KalmanFilter`` that the numpy path
    uses: ``x`` (12, 1), ``P`` (12, 12), ``F`` (12, 12), ``Q`` (12, 12), ``R`` (6, 6), ``H`` (6, 12)."""
    __slots__ = ("x", "P", "F", "Q", "R", "H")

    def __init__(self):
        self.x, self.P, self.F, self.Q = np.zeros((12, 1)), np.eye(12), np.eye(12), np.eye(12)
        self.R, self.H = np.eye(6), np.zeros((6, 12))


def check_pose(T: np.ndarray, what: str = "pose") -> np.ndarray:
    """Validate a rigid transform (4, 4): finite, orthonormal rotation, last row [0 0 0 1]
    (:func:`geometry.transforms.check_rigid`; :class:`DetectionError` otherwise)."""
    return check_rigid(T, what, DetectionError)


@dataclass
class Innovation:
    """Innovation of one measurement against the current prediction.

    y: (6,) Log(T_pred^-1 Z') [rad, m]; S, S_inv: (6, 6); d2: squared Mahalanobis distance;
    R: (6, 6) measurement noise used; Z_aligned: (4, 4) measurement after symmetry alignment.
    """
    y: np.ndarray
    S: np.ndarray
    S_inv: np.ndarray
    d2: float
    R: np.ndarray
    Z_aligned: np.ndarray
    mode_S_inv: Optional[np.ndarray] = None    # rest_mode: (M, 6, 6) each model's S^-1 for this R


@dataclass
class FilterRecord:
    """One time step of a filter's history (what :func:`smooth_track` needs).

    prior_*: state predicted from the previous record (equal to the posterior for the first);
    F: (12, 12) transition from the previous record (None for the first); post_*: after the
    update (equal to prior when no measurement was accepted). T in the world frame, 4x4;
    xi (6,) body twist [rad/s, m/s]; P (12, 12).
    """
    stamp_ns: int
    prior_T: np.ndarray
    prior_xi: np.ndarray
    prior_P: np.ndarray
    F: Optional[np.ndarray]
    post_T: np.ndarray
    post_xi: np.ndarray
    post_P: np.ndarray
    updated: bool = False
    d2: float = float("nan")


class PoseFilter:
    """Causal error-state filter for one object pose (see the module docstring).

    Args:
        config: filter settings.
        T_world_obj: (4, 4) first measurement, starts the nominal pose.
        stamp_ns: its time stamp, integer nanoseconds.
        confidence: detector confidence of the first measurement (sets the initial pose covariance).
        symmetry: :class:`ObjectSymmetry`, (K, 4, 4) transforms, catalogue dict or None.
        record: keep a :class:`FilterRecord` per stamp (for :func:`smooth_track`).
        max_history: records kept (oldest dropped).
    """

    def __init__(self, config: FilterConfig, T_world_obj: np.ndarray, stamp_ns: int,
                 confidence: float = 1.0, symmetry=None, record: bool = False,
                 max_history: int = 100000):
        self.config = config
        self.symmetry: ObjectSymmetry = as_symmetry(symmetry)
        self._q_cache: tuple[float, np.ndarray] = (-1.0, np.zeros((12, 12)))
        self.record = record
        self.max_history = max_history
        self.history: list[FilterRecord] = []
        self.noise = NoiseAdaptation(config)      # the measurement noise and its learned factors (tracking.noise)
        self.imm = ModeMixture(config)             # rest_mode: the models [at rest, (steady,) moving] (tracking.imm)
        self._warm: Optional[list] = None    # adapt_warmup: the track's steps since (re)start, to re-filter
        self._replaying = False
        self.restart(T_world_obj, stamp_ns, confidence)

    def restart(self, T_world_obj: np.ndarray, stamp_ns: int, confidence: float = 1.0) -> None:
        """Start again at a measured pose (velocity zero, covariance as at creation). The
        history goes on (a record predicted for this stamp is replaced); the restart record has
        no transition, so :func:`smooth_track` smooths before and after it apart."""
        config = self.config
        self._T = check_pose(T_world_obj, "initial pose").copy()
        self._xi = np.zeros(6)
        self._stamp = _as_stamp(stamp_ns)
        self.imm.reset()
        if not self._replaying:
            self._warm = [(self._T.copy(), self._stamp, confidence)] if self.noise.warming else None
        if config.use_filterpy_update:
            from filterpy.kalman import KalmanFilter
            kf = KalmanFilter(dim_x=12, dim_z=6)
        else:
            kf = FilterMatrices()
        kf.H = _H.copy()
        kf.x = np.zeros((12, 1))
        kf.R = self.noise.noise(confidence)
        P0 = np.zeros((12, 12))
        P0[:6, :6] = kf.R
        P0[6:9, 6:9] = np.eye(3) * config.init_sigma_omega ** 2
        P0[9:, 9:] = np.eye(3) * config.init_sigma_v ** 2
        kf.P = P0
        self._kf = kf
        if self.record:
            while self.history and self.history[-1].stamp_ns >= self._stamp:
                self.history.pop()
            self.history.append(FilterRecord(self._stamp, self._T.copy(), self._xi.copy(), P0.copy(), None,
                                             self._T.copy(), self._xi.copy(), P0.copy(), True, 0.0))

    # --- state ----------------------------------------------------------------------------
    @property
    def T(self) -> np.ndarray:
        """Nominal pose T_world_obj (4, 4), metres (a copy)."""
        return self._T.copy()

    @property
    def velocity(self) -> np.ndarray:
        """Twist (6,): [omega (rad/s), v (m/s)]; omega in the object frame, v in the object frame
        (``body_twist``) or the world frame (``decoupled``)."""
        return self._xi.copy()

    @property
    def adaptive(self) -> bool:
        return self.noise.adaptive

    @property
    def noise_scale(self) -> np.ndarray:
        """(2,) the learned factor on the confidence-scaled measurement noise [rotation,
        translation] (``adaptive``; 1 otherwise)."""
        return np.sqrt(self.noise.k2)

    def _refilter(self, inn: Innovation, confidence: float) -> Innovation:
        """Warm-up: run the track again from its first measurement with the noise factors
        learned so far (its steps since the (re)start are kept until the warm-up ends), and
        return this measurement's innovation against that prediction. The covariance built
        with the first measurements' R(c) of the raw confidence (centimetres for estimates
        within millimetres) is thereby replaced by the one those factors give: the pose
        covariance shrinks with R, the velocity's stays what the prior and the measurements
        support. From the second innovation on: one is too few (a can's first two estimates
        agreed within 1 deg, its third, 16 deg off, fell out of the gate)."""
        (T0, stamp0, c0), *steps = self._warm
        self._replaying = True
        try:
            self.restart(T0, stamp0, c0)
            for st in steps:
                if isinstance(st, tuple):
                    self._apply(self.innovation(st[0], st[1]))
                else:
                    self.predict(st)
            return self.innovation(inn.Z_aligned, confidence)
        finally:
            self._replaying = False

    @property
    def rest_probability(self) -> float:
        """``rest_mode``: the probability that the object is at rest (after the last update, or
        the prior one after a prediction without measurement); NaN without ``rest_mode``."""
        return float(self.imm.mu[0]) if self.config.rest_mode else float("nan")

    @property
    def decoupled(self) -> bool:
        return self.config.motion_model == MotionModel.DECOUPLED

    @property
    def P(self) -> np.ndarray:
        """Error-state covariance (12, 12) of [dtheta (rad), dp (m), domega (rad/s), dv (m/s)]."""
        return self._kf.P.copy()

    @property
    def pose_covariance(self) -> np.ndarray:
        """Pose covariance (6, 6) of the right perturbation [dtheta (rad), dp (m)]."""
        return self._kf.P[:6, :6].copy()

    @property
    def stamp_ns(self) -> int:
        return self._stamp

    @property
    def kf(self) -> "FilterMatrices":
        """P, F, Q, R, H of the error state (x stays 0 between steps): a :class:`FilterMatrices`, or
        filterpy's ``KalmanFilter`` with ``use_filterpy_update``."""
        return self._kf

    # --- predict ----------------------------------------------------------------------------
    def transition(self, dt: float) -> np.ndarray:
        """Error-state transition F (12, 12) over ``dt`` seconds about the current nominal."""
        return transition(self._xi, *motion(self._T, self._xi, dt, self.decoupled), dt)

    def predicted_pose(self, dt: float) -> np.ndarray:
        """T_world_obj (4, 4) ``dt`` seconds ahead under the motion model (``rest_mode``: the
        moving model's own state moved on, which for an object at rest stays where it is; the
        start of ICP in refine mode); the state is unchanged."""
        dt = min(max(float(dt), 0.0), self.config.max_dt)
        if self.imm.modes is None:
            return motion(self._T, self._xi, dt, self.decoupled)[0].copy()
        d = self.imm.modes[0][-1]
        return motion(self._T @ se3_exp(d[:6]), self._xi + d[6:], dt, self.decoupled)[0].copy()

    def predict(self, stamp_ns: int) -> None:
        """Propagate nominal pose and covariance to ``stamp_ns`` (no-op for the same stamp)."""
        stamp_ns = _as_stamp(stamp_ns)
        if stamp_ns < self._stamp:
            raise StampError(f"stamp {stamp_ns} ns is before the filter's stamp {self._stamp} ns")
        if stamp_ns == self._stamp:
            return
        if self._warm is not None and not self._replaying:
            self._warm.append(stamp_ns)
        dt = min((stamp_ns - self._stamp) * 1e-9, self.config.max_dt)
        T_next, E = motion(self._T, self._xi, dt, self.decoupled)
        F = transition(self._xi, T_next, E, dt)
        if self._q_cache[0] != dt:
            self._q_cache = (dt, process_noise(self.config, dt))
        Q = self._q_cache[1]
        if self.decoupled:                 # dp is body-frame, dv world-frame
            Q = decoupled_process_noise(Q, T_next)
        kf = self._kf
        if self.config.rest_mode:          # the smoother keeps the moving model's transition F
            kf.P, d = self.imm.predict(kf.P, self._T, T_next, self._xi, F, Q)
            kf.F, kf.Q = F, Q
            self._xi = self._xi + d[6:]
            T_next = T_next @ se3_exp(d[:6])
        elif self.config.use_filterpy_update:
            kf.predict(F=F, Q=Q)
        else:
            kf.F, kf.Q = F, Q
            P = F @ kf.P @ F.T + Q
            kf.P = 0.5 * (P + P.T)
        self._T = T_next
        self._stamp = stamp_ns
        if self.record:
            P = kf.P.copy()
            self.history.append(FilterRecord(stamp_ns, self._T.copy(), self._xi.copy(), P, F,
                                             self._T.copy(), self._xi.copy(), P, False))
            if len(self.history) > self.max_history:
                del self.history[0]
                self.history[0].F = None

    # --- update -----------------------------------------------------------------------------
    def innovation(self, Z_world_obj: np.ndarray, confidence: float = 1.0,
                   R: Optional[np.ndarray] = None) -> Innovation:
        """Innovation of a measurement (4, 4) against the current (predicted) state; no update.
        ``R``: the measurement's own (6, 6) covariance instead of the configured noise."""
        if R is not None:
            R = np.asarray(R, float)
        else:
            R = self.noise.noise(confidence)
        S = self._kf.P[:6, :6] + R
        mode_S_inv = None
        if self.imm.modes is not None:    # rest_mode: every model's S inverted in the same call
            D, Ps = self.imm.modes
            inv = np.linalg.inv(np.concatenate([S[None], Ps[:, :6, :6] + R]))
            S_inv, mode_S_inv = inv[0], inv[1:]
        else:
            S_inv = np.linalg.inv(S)
        Z = np.asarray(Z_world_obj, float)
        if self.symmetry.symmetric:
            Z = self.symmetry.closest(self._T, Z, S_inv)
        y = se3_log(se3_inv(self._T) @ Z)
        d2 = float(y @ S_inv @ y)
        if mode_S_inv is not None:        # rest_mode: plausible under any model (the union of their gates)
            Y = y[None, :] - D[:, :6]
            d2 = min(d2, float((Y[:, None, :] @ mode_S_inv @ Y[:, :, None]).min()))
        return Innovation(y, S, S_inv, d2, R, Z, mode_S_inv)

    def gate_ok(self, inn: Innovation) -> bool:
        """True when the innovation passes the chi^2 gate (always when gating is off)."""
        return (not self.config.gate) or inn.d2 <= self.config.gate_chi2

    def update(self, Z_world_obj: np.ndarray, confidence: float = 1.0,
               innovation: Optional[Innovation] = None) -> tuple[bool, Innovation]:
        """Gate, then update with a measurement at the current stamp.

        Returns (accepted, innovation). A rejected measurement leaves the state unchanged.
        """
        inn = innovation if innovation is not None else self.innovation(Z_world_obj, confidence)
        if not self.gate_ok(inn):
            if self.record:
                self.history[-1].d2 = inn.d2
            return False, inn
        if self.adaptive:      # rest_mode: the moving model's innovation (a lagging rest model's would inflate R)
            self.noise.adapt(inn.y if self.imm.modes is None else inn.y - self.imm.modes[0][-1, :6], confidence)
            if self._warm is not None and not self.noise.warming:
                self._warm = None                # warm-up over: the steps are no longer needed
            elif self._warm is not None:
                if self.noise.n >= 2:
                    inn = self._refilter(inn, confidence)
                self._warm.append((inn.Z_aligned, confidence))
        self._apply(inn)
        return True, inn

    def _apply(self, inn: Innovation) -> None:
        """The Kalman update with an accepted innovation (no gate, no noise learning)."""
        kf = self._kf
        if self.imm.modes is not None:
            kf.P, dx = self.imm.update(inn.y, inn.R, inn.mode_S_inv)
            kf.R = inn.R
        elif self.config.use_filterpy_update:
            kf.update(inn.y.reshape(6, 1), R=inn.R)
            dx = kf.x.ravel().copy()
            kf.x = np.zeros((12, 1))
        else:
            P = kf.P
            K = P[:, :6] @ inn.S_inv
            dx = K @ inn.y
            A = _I12.copy()
            A[:, :6] -= K
            P = A @ P @ A.T + K @ inn.R @ K.T
            kf.P = 0.5 * (P + P.T)
            kf.R = inn.R
        self._T = self._T @ se3_exp(dx[:6])
        self._xi = self._xi + dx[6:]
        if self.record:
            rec = self.history[-1]
            rec.post_T, rec.post_xi, rec.post_P = self._T.copy(), self._xi.copy(), kf.P.copy()
            rec.updated, rec.d2 = True, inn.d2

    def step(self, stamp_ns: int, Z_world_obj: Optional[np.ndarray] = None,
             confidence: float = 1.0) -> tuple[bool, Optional[Innovation]]:
        """Predict to ``stamp_ns``, then update with ``Z_world_obj`` if given."""
        self.predict(stamp_ns)
        if Z_world_obj is None:
            return False, None
        return self.update(Z_world_obj, confidence)


@dataclass
class SmoothedTrack:
    """Smoothed trajectory: stamps_ns (N,), T_world_obj (N, 4, 4), covariance (N, 6, 6) of the
    pose, covariance_full (N, 12, 12), velocity (N, 6) body twist [rad/s, m/s], updated (N,) bool
    (whether a measurement was accepted at that stamp)."""
    stamps_ns: np.ndarray
    T_world_obj: np.ndarray
    covariance: np.ndarray
    covariance_full: np.ndarray
    velocity: np.ndarray
    updated: np.ndarray


def smooth_track(history: Sequence[FilterRecord]) -> SmoothedTrack:
    """Rauch-Tung-Striebel smoothing of a recorded filter history (see the module docstring).

    A record without a transition (``F`` None: the filter was started or re-seeded there)
    begins a new segment; segments are smoothed apart."""
    n = len(history)
    if n == 0:
        raise ValueError("smooth_track: empty history")
    T_s = np.empty((n, 4, 4))
    xi_s = np.empty((n, 6))
    P_s = np.empty((n, 12, 12))
    for k in range(n - 1, -1, -1):
        cur = history[k]
        nxt = history[k + 1] if k + 1 < n else None
        if nxt is None or nxt.F is None:            # the last record of a segment: its posterior
            T_s[k], xi_s[k], P_s[k] = cur.post_T, cur.post_xi, cur.post_P
            continue
        F, P_pred = nxt.F, nxt.prior_P
        # C = P_k F^T P_pred^-1  (P_pred symmetric)
        C = np.linalg.solve(P_pred, F @ cur.post_P).T
        e = np.empty(12)
        e[:6] = se3_log(se3_inv(nxt.prior_T) @ T_s[k + 1])
        e[6:] = xi_s[k + 1] - nxt.prior_xi
        d = C @ e
        T_s[k] = cur.post_T @ se3_exp(d[:6])
        xi_s[k] = cur.post_xi + d[6:]
        P = cur.post_P + C @ (P_s[k + 1] - P_pred) @ C.T
        P_s[k] = 0.5 * (P + P.T)
    return SmoothedTrack(np.array([h.stamp_ns for h in history], dtype=np.int64), T_s,
                         P_s[:, :6, :6].copy(), P_s, xi_s, np.array([h.updated for h in history]))


def _as_stamp(stamp_ns) -> int:
    if isinstance(stamp_ns, (bool, float)) or not isinstance(stamp_ns, (int, np.integer)):
        raise StampError(f"stamp {stamp_ns!r}: expected integer nanoseconds")
    return int(stamp_ns)
