"""Batched LQR tracker of NAVSIM v1.1's PDM simulator (docs/pdms.md §4.4-§4.5), vectorized over proposals.

Reference profiles come from two regularised least-squares fits on the 41 reference poses (velocity with
NAVSIM's "jerk penalty" matrix as it really is — not a difference matrix — and curvature). The velocity fit
matrix (A^T A + 1e-4 R^T R) does not depend on the headings (cos^2 + sin^2 = 1), so its pseudo-inverse is
computed once; the curvature fit is a batched solve (it depends on each proposal's velocity profile).
The lateral 10-step system composition is written out element-wise: the transition matrices are
I + (two off-diagonal entries), and the element-wise form is bit-identical to the dense einsum.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Tuple

import numpy as np

from ..common.vehicle import PACIFICA_WHEEL_BASE

DT = 0.1  # tracker discretisation [s]
HORIZON = 10
Q_LON, R_LON = 10.0, 1.0
Q_LAT = (1.0, 10.0, 0.0)
R_LAT = 1.0
JERK_PENALTY = 1e-4
CURVATURE_RATE_PENALTY = 1e-2
INITIAL_CURVATURE_PENALTY = 1e-10
STOPPING_GAIN = 0.5
STOPPING_VELOCITY = 0.2


def wrap(a: np.ndarray) -> np.ndarray:
    """normalize_angle: atan2(sin a, cos a), range (-pi, pi]."""
    return np.arctan2(np.sin(a), np.cos(a))


@lru_cache(maxsize=4)
def _velocity_fit_operator(m: int) -> np.ndarray:
    """(m, m) pinv(A^T A + jerk R^T R) for m displacements (A's heading factors cancel)."""
    c = np.zeros((m, m))  # c[i] = coefficient row of displacement i
    c[:, 0] = DT
    for i in range(m):
        c[i, 1 : i + 1] = DT * DT
    ata = c.T @ c
    banded = np.zeros((m - 2, m - 1))
    eye = np.eye(m - 2)
    banded[:, 1:] = eye
    banded[:, :-1] = -eye  # NAVSIM's matrix: the -I write overwrites most of the +I band
    r = np.concatenate([np.zeros((m - 2, 1)), banded], axis=1)
    return np.linalg.pinv(ata + JERK_PENALTY * (r.T @ r))


def _profile(initial: np.ndarray, derivatives: np.ndarray) -> np.ndarray:
    cs = np.cumsum(derivatives * DT, axis=-1)
    return initial[:, None] + np.pad(cs, [(0, 0), (1, 0)])


def _fit_matrix(m: int) -> np.ndarray:
    """(m, m) A^T of the velocity fit: A^T y = y @ c."""
    c = np.tril(np.full((m, m), DT * DT), 0)
    c[:, 0] = DT
    return c


def fit_profiles_compiled(poses: np.ndarray, trig=None):
    """:func:`fit_profiles` with the element-wise parts compiled (:mod:`.kernels`); the matrix products stay
    numpy (BLAS). ``trig``: the (sin, cos) (P, 41) of the headings when already computed (stage A computes
    them). Returns v, k and sin, cos."""
    from .kernels import curvature_rts, heading_trig, profile_inputs, velocity_profile

    sin, cos = trig if trig is not None else heading_trig(poses)
    proj, dh = profile_inputs(poses, sin, cos)
    m = proj.shape[1]
    z = (proj @ _fit_matrix(m)) @ _velocity_fit_operator(m).T
    v = velocity_profile(z)
    return v, curvature_rts(v, dh), sin, cos


def fit_profiles(poses: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(P, 41, 3) reference poses -> velocity (P, 40) and curvature (P, 40) profiles."""
    dxy = np.diff(poses[..., :2], axis=1)  # (P, 40, 2)
    dh = wrap(np.diff(poses[..., 2], axis=1))  # (P, 40)
    h = poses[:, :-1, 2]
    m = dxy.shape[1]
    proj = np.cos(h) * dxy[..., 0] + np.sin(h) * dxy[..., 1]  # (P, 40)
    aty = proj @ _fit_matrix(m)  # (P, 40): A^T y
    z = aty @ _velocity_fit_operator(m).T
    v = _profile(z[:, 0], z[:, 1:])  # (P, 40)
    return v, _curvature_rts(v, dh)


def _curvature_rts(v: np.ndarray, dh: np.ndarray) -> np.ndarray:
    """Curvature profile (P, 40) of NAVSIM's regularised least squares
    min_w ||A'w - dH||^2 + 1e-10 k0^2 + 1e-2 sum r_j^2, with k_i = k0 + dt sum_{j<i} r_j and (A'w)_i = dt v_i k_i.

    That problem is a scalar random walk observed through H_i = dt v_i, so its minimiser is the
    Rauch-Tung-Striebel smoother mean: O(m) per proposal instead of a 40x40 solve (agrees with the
    pseudo-inverse solution to ~1e-13)."""
    P, m = v.shape
    H = v * DT
    q_inc = DT * DT / CURVATURE_RATE_PENALTY  # variance of k_{i+1} - k_i
    mean = np.zeros(P)
    var = np.full(P, 1.0 / INITIAL_CURVATURE_PENALTY)
    mf = np.empty((P, m))
    vf = np.empty((P, m))
    for i in range(m):
        if i:
            var = var + q_inc
        var = var / (H[:, i] * H[:, i] * var + 1.0)  # posterior variance (no 1 - kH cancellation)
        mean = mean + (var * H[:, i]) * (dh[:, i] - H[:, i] * mean)
        mf[:, i], vf[:, i] = mean, var
    out = np.empty((P, m))
    out[:, -1] = mf[:, -1]
    for i in range(m - 2, -1, -1):
        g = vf[:, i] / (vf[:, i] + q_inc)
        out[:, i] = mf[:, i] + g * (out[:, i + 1] - mf[:, i])
    return out


class BatchLQRTracker:
    """Tracks P reference pose sequences (P, 41, 3); call ``command(k, states)`` for iteration k = 0..39."""

    def __init__(self, reference_poses: np.ndarray):
        self.poses = reference_poses
        self.v_profile, self.k_profile = fit_profiles(reference_poses)
        self.ref_x = np.ascontiguousarray(reference_poses[..., 0].T)  # (41, P) rows per iteration
        self.ref_y = np.ascontiguousarray(reference_poses[..., 1].T)
        self.ref_h = np.ascontiguousarray(reference_poses[..., 2].T)
        self.ref_sin, self.ref_cos = np.sin(self.ref_h), np.cos(self.ref_h)

    def command(self, k: int, states: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(P, 11) current states -> (acceleration command, steering-rate command), each (P,)."""
        ex = states[:, 0] - self.ref_x[k]
        ey = states[:, 1] - self.ref_y[k]
        e_lat = -ex * self.ref_sin[k] + ey * self.ref_cos[k]
        e_head = wrap(states[:, 2] - self.ref_h[k])
        steer = states[:, 7]
        v = states[:, 3]
        n_prof = self.v_profile.shape[1]
        ridx = min(k + HORIZON, n_prof - 1)
        v_ref = self.v_profile[:, ridx]
        length = ridx - k
        curv = np.empty((len(states), HORIZON))
        curv[:, :length] = self.k_profile[:, k:ridx]
        if length < HORIZON:
            curv[:, length:] = self.k_profile[:, ridx, None]

        accel = np.zeros(len(states))
        rate = np.zeros(len(states))
        stop = (v_ref <= STOPPING_VELOCITY) & (v <= STOPPING_VELOCITY)
        accel[stop] = -STOPPING_GAIN * (v[stop] - v_ref[stop])
        go = ~stop
        b_lon = HORIZON * DT
        inverse = -1 / (b_lon * Q_LON * b_lon + R_LON)
        if go.all():  # the usual case: no masking copies
            a_go = inverse * b_lon * Q_LON * (1.0 * v + 0.0 - v_ref)
            return a_go, self._lateral(e_lat, e_head, steer, v, a_go, curv)
        if go.any():
            vg, vrg = v[go], v_ref[go]
            a_go = inverse * b_lon * Q_LON * (1.0 * vg + 0.0 - vrg)
            accel[go] = a_go
            rate[go] = self._lateral(e_lat[go], e_head[go], steer[go], vg, a_go, curv[go])
        return accel, rate

    @staticmethod
    def _lateral(e_lat, e_head, steer, v, a_go, curv) -> np.ndarray:
        """Steering-rate command. The linearisation speeds u_j = v + cumsum(a dt) (u_0 = v) are accumulated
        step by step, which is exactly numpy's sequential cumsum."""
        n = len(e_lat)
        # A = [[1, p, q], [0, 1, r], [0, 0, 1]], B = (b0, b1, b2), g = (g0, g1, 0)
        p = np.zeros(n)
        q = np.zeros(n)
        r = np.zeros(n)
        b0 = np.zeros(n)
        b1 = np.zeros(n)
        b2 = np.zeros(n)
        g0 = np.zeros(n)
        g1 = np.zeros(n)
        step = a_go * DT
        acc = np.zeros(n)
        for j in range(HORIZON):
            uj = v + acc
            acc = acc + step
            a = uj * DT
            bb = uj * DT / PACIFICA_WHEEL_BASE
            gamma = -uj * curv[:, j] * DT
            q = q + a * r
            p = p + a
            r = r + bb
            b0 = b0 + a * b1
            b1 = b1 + bb * b2
            b2 = b2 + DT
            g0 = g0 + a * g1
            g1 = g1 + gamma
        x0 = ((e_lat + p * e_head) + q * steer) + g0
        x1 = wrap((e_head + r * steer) + g1)
        x2 = wrap(steer + 0.0)
        bq0, bq1, bq2 = b0 * Q_LAT[0], b1 * Q_LAT[1], b2 * Q_LAT[2]
        inv = -1 / (((bq0 * b0 + bq1 * b1) + bq2 * b2) + R_LAT)
        tail = (bq0 * x0 + bq1 * x1) + bq2 * x2
        return inv * tail
