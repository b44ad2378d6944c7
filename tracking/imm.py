"""The pose filter's rest mode: an interacting multiple model (IMM; Bar-Shalom, Li and
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, ch. 11) of the
constant-velocity model ("moving"), one "at rest" (pose held, velocity 0) and optionally a
"steady" one between them (:mod:`tracking.pose_filter` describes the model).

All models share the filter's nominal state; each keeps its own error-state offset from it
(12,) and covariance (12, 12). :class:`ModeMixture` does the mixing, per-model prediction and
combination, and the per-model update with the probabilities that follow the likelihoods.
"""
from __future__ import annotations

import functools
from typing import Optional

import numpy as np

from .config import FilterConfig
from geometry.lie import se3_inv, se3_log

__all__ = ["ModeMixture", "switch_matrix"]

_I12 = np.eye(12)


@functools.lru_cache(maxsize=8)
def _identities(n: int) -> np.ndarray:
    """(n, 12, 12) identity matrices (read-only: copy before writing)."""
    a = np.broadcast_to(_I12, (n, 12, 12)).copy()
    a.flags.writeable = False
    return a


@functools.lru_cache(maxsize=8)
def switch_matrix(n: int, p: float) -> np.ndarray:
    """IMM mode transitions (n, n): stay with 1 - p, switch to each other mode with p / (n - 1) (read-only)."""
    Pi = np.full((n, n), p / (n - 1))
    np.fill_diagonal(Pi, 1 - p)
    Pi.flags.writeable = False
    return Pi


class ModeMixture:
    """The models [at rest, (steady,) moving] of one filter: probabilities ``mu`` (M,) and, once
    predicted, ``modes`` = (offsets from the nominal (M, 12), covariances (M, 12, 12))."""

    def __init__(self, config: FilterConfig):
        # each model's process noise, a factor on the moving model's sigma (the first holds the pose)
        self.sigma = np.array([config.rest_sigma_scale] + ([config.steady_sigma_scale] if config.steady_sigma_scale > 0
                                                           else []) + [1.0])
        self.n = len(self.sigma)
        self.switch_prob = config.rest_switch_prob
        self.reset()

    def reset(self) -> None:
        self.mu = np.full(self.n, 1.0 / self.n)
        self.modes: Optional[tuple[np.ndarray, np.ndarray]] = None

    def predict(self, P: np.ndarray, T: np.ndarray, T_next: np.ndarray, xi: np.ndarray, F: np.ndarray,
                Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mixing, each model's prediction (at rest: pose ``T`` held, velocity 0; the others:
        ``F`` with their share of ``Q``) and their combination. ``P``: the filter's covariance,
        ``T``/``xi``: its nominal now, ``T_next``: the moving nominal predicted. Returns (the
        combined covariance (12, 12), its mean d (12,), about which the caller re-centres the
        nominal); sets the models' offsets (about d), covariances and prior probabilities."""
        n = self.n
        if self.modes is None:
            D, Ps = np.zeros((n, 12)), np.broadcast_to(P, (n, 12, 12))
        else:
            D, Ps = self.modes
        Pi = switch_matrix(n, self.switch_prob)            # Pi[i, j] = P(mode j now | mode i before)
        c = self.mu @ Pi                                   # prior probabilities now
        W = (Pi * self.mu[:, None]).T / c[:, None]         # W[j, i] = P(mode i before | mode j now)
        dm = W @ D                                         # mixed offsets (n, 12)
        E = D[None, :, :] - dm[:, None, :]                 # (j, i, 12): each before-mode about mode j's mix
        Pm = (W @ Ps.reshape(n, 144)).reshape(n, 12, 12) + (E.transpose(0, 2, 1) * W[:, None, :]) @ E
        pred_D, pred_P = np.empty((n, 12)), np.empty((n, 12, 12))
        F66 = F[:6, :6]                                  # at rest: pose held, velocity 0
        pred_D[0, :6] = F66 @ dm[0, :6] + se3_log(se3_inv(T_next) @ T)
        pred_D[0, 6:] = -xi                              # relative to the moving nominal
        pred_P[0] = Q * self.sigma[0] ** 2
        pred_P[0, :6, :6] += F66 @ Pm[0, :6, :6] @ F66.T
        pred_D[1:] = dm[1:] @ F.T
        pred_P[1:] = F @ Pm[1:] @ F.T + Q[None] * (self.sigma[1:] ** 2)[:, None, None]
        d = c @ pred_D
        e = pred_D - d
        P = (c @ pred_P.reshape(n, 144)).reshape(12, 12) + (e.T * c) @ e
        self.modes = (e, pred_P)
        self.mu = c
        return 0.5 * (P + P.T), d

    def update(self, y: np.ndarray, R: np.ndarray, mode_S_inv: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Each model's Kalman update with innovation ``y`` (6,) and noise ``R`` (6, 6) (its S^-1
        ``mode_S_inv`` (M, 6, 6) if computed already), its likelihood, the probabilities, the
        combination. Returns (covariance (12, 12), correction dx (12,)); the models' offsets are
        re-centred on dx."""
        D, Ps = self.modes                               # all models at once, stacked (M, ...)
        n = len(D)
        Y = y[None, :] - D[:, :6]
        S = Ps[:, :6, :6] + R
        S_inv = mode_S_inv if mode_S_inv is not None else np.linalg.inv(S)
        K = Ps[:, :, :6] @ S_inv                          # (M, 12, 6)
        dxs = D + (K @ Y[:, :, None])[:, :, 0]
        A = _identities(n).copy()
        A[:, :, :6] -= K
        Kt = K.transpose(0, 2, 1)
        Pn = A @ Ps @ A.transpose(0, 2, 1) + K @ R @ Kt
        logl = -0.5 * ((Y[:, None, :] @ S_inv @ Y[:, :, None])[:, 0, 0] + np.linalg.slogdet(S)[1])
        w = self.mu * np.exp(logl - logl.max())
        self.mu = np.minimum(np.maximum(w / w.sum(), 1e-6), 1 - 1e-6)     # np.clip's values, a fifth of its time
        dx = self.mu @ dxs
        e = dxs - dx
        P = (self.mu @ Pn.reshape(n, 144)).reshape(12, 12) + (e.T * self.mu) @ e   # sum_j m_j (P_j + e_j e_j^T)
        self.modes = (e, Pn)
        return 0.5 * (P + P.T), dx
