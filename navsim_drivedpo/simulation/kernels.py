"""numba kernels of the PDM simulation (backend ``"numba"``, :mod:`.backend`): the curvature smoother of the
LQR tracker's profile fit and the fused 40-step loop (LQR command + kinematic bicycle) per proposal.

Each kernel repeats the numpy path's operations in the same order (no fast-math, no contraction), so the
results are the numpy path's except where a libm function differs from numpy's own SIMD implementation
(``tan`` and ``atan2`` on AVX-512 builds of numpy: at most an ulp, the same spread as numpy across CPUs).
The profile fit's matrix products stay in numpy (BLAS). Compiled on first use and cached on disk
(``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

from ..common.vehicle import PACIFICA_WHEEL_BASE, REAR_AXLE_TO_CENTER
from .kinematic_bicycle import ACCEL_TAU, DT_MODEL, MAX_STEERING, STEERING_TAU
from .lqr_tracker import (
    CURVATURE_RATE_PENALTY,
    DT,
    HORIZON,
    INITIAL_CURVATURE_PENALTY,
    Q_LAT,
    Q_LON,
    R_LAT,
    R_LON,
    STOPPING_GAIN,
    STOPPING_VELOCITY,
)

_Q0, _Q1, _Q2 = Q_LAT
_TWO_PI = 2 * np.pi
_PI = np.pi


@njit(cache=True, nogil=True)
def curvature_rts(v: np.ndarray, dh: np.ndarray) -> np.ndarray:
    """:func:`.lqr_tracker._curvature_rts` per proposal: forward filter, backward smoother."""
    P, m = v.shape
    q_inc = DT * DT / CURVATURE_RATE_PENALTY
    out = np.empty((P, m))
    mf = np.empty(m)
    vf = np.empty(m)
    for p in range(P):
        mean = 0.0
        var = 1.0 / INITIAL_CURVATURE_PENALTY
        for i in range(m):
            if i:
                var = var + q_inc
            h = v[p, i] * DT
            var = var / (h * h * var + 1.0)
            mean = mean + (var * h) * (dh[p, i] - h * mean)
            mf[i] = mean
            vf[i] = var
        out[p, m - 1] = mf[m - 1]
        for i in range(m - 2, -1, -1):
            g = vf[i] / (vf[i] + q_inc)
            out[p, i] = mf[i] + g * (out[p, i + 1] - mf[i])
    return out


@njit(cache=True, nogil=True)
def profile_inputs(poses: np.ndarray):
    """(P, 41, 3) reference poses -> the element-wise inputs of :func:`.lqr_tracker.fit_profiles` and the tracker:
    proj (P, 40) displacement along the heading, dh (P, 40) raw heading differences (wrapped by the caller
    with numpy's arctan2), sin and cos (P, 41) of the headings."""
    P, K = poses.shape[0], poses.shape[1]
    proj = np.empty((P, K - 1))
    dh = np.empty((P, K - 1))
    sin = np.empty((P, K))
    cos = np.empty((P, K))
    for p in range(P):
        for k in range(K):
            sin[p, k] = math.sin(poses[p, k, 2])
            cos[p, k] = math.cos(poses[p, k, 2])
        for k in range(K - 1):
            dx = poses[p, k + 1, 0] - poses[p, k, 0]
            dy = poses[p, k + 1, 1] - poses[p, k, 1]
            proj[p, k] = cos[p, k] * dx + sin[p, k] * dy
            dh[p, k] = poses[p, k + 1, 2] - poses[p, k, 2]
    return proj, dh, sin, cos


@njit(cache=True, nogil=True)
def velocity_profile(z: np.ndarray) -> np.ndarray:
    """:func:`.lqr_tracker._profile` of the fitted (P, m) parameters z: v_0 = z_0, v_j = z_0 + sum_{i<=j} z_i dt
    (accumulated in order, as numpy's cumsum)."""
    P, m = z.shape
    v = np.empty((P, m))
    for p in range(P):
        v[p, 0] = z[p, 0] + 0.0
        acc = 0.0
        for j in range(1, m):
            acc = acc + z[p, j] * DT if j > 1 else z[p, j] * DT
            v[p, j] = z[p, 0] + acc
    return v


@njit(inline="always")
def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


@njit(cache=True, nogil=True)
def simulate_loop(
    poses: np.ndarray, ref_sin: np.ndarray, ref_cos: np.ndarray, v_prof: np.ndarray, k_prof: np.ndarray, start
) -> np.ndarray:
    """(P, 41, 3) reference poses, their heading sines/cosines (P, 41), profiles (P, 40) and the (11,) start
    state -> (P, 41, 11) states: :meth:`.lqr_tracker.BatchLQRTracker.command` then
    :func:`.kinematic_bicycle.propagate` for t = 1..40, one proposal at a time."""
    P, T = poses.shape[0], poses.shape[1]
    n_prof = v_prof.shape[1]
    out = np.empty((P, T, 11))
    curv = np.empty(HORIZON)
    b_lon = HORIZON * DT
    inverse = -1 / (b_lon * Q_LON * b_lon + R_LON)
    dt = DT_MODEL
    ka = dt / (dt + ACCEL_TAU)
    ks = dt / (dt + STEERING_TAU)
    for p in range(P):
        for c in range(11):
            out[p, 0, c] = start[c]
        tan_steer = math.tan(start[7])  # tan of the current steering angle, carried from the previous step
        for t in range(1, T):
            k = t - 1
            x, y, h, v = out[p, k, 0], out[p, k, 1], out[p, k, 2], out[p, k, 3]
            a, steer, omega = out[p, k, 5], out[p, k, 7], out[p, k, 9]
            # --- LQR command (BatchLQRTracker.command)
            ridx = min(k + HORIZON, n_prof - 1)
            v_ref = v_prof[p, ridx]
            if (v_ref <= STOPPING_VELOCITY) and (v <= STOPPING_VELOCITY):
                accel = -STOPPING_GAIN * (v - v_ref)
                rate = 0.0
            else:
                ex = x - poses[p, k, 0]
                ey = y - poses[p, k, 1]
                e_lat = -ex * ref_sin[p, k] + ey * ref_cos[p, k]
                e_head = _wrap(h - poses[p, k, 2])
                length = ridx - k
                for j in range(HORIZON):
                    curv[j] = k_prof[p, k + j] if j < length else k_prof[p, ridx]
                accel = inverse * b_lon * Q_LON * (1.0 * v + 0.0 - v_ref)
                # lateral (BatchLQRTracker._lateral)
                pp = 0.0
                q = 0.0
                r = 0.0
                b0 = 0.0
                b1 = 0.0
                b2 = 0.0
                g0 = 0.0
                g1 = 0.0
                step = accel * DT
                acc = 0.0
                for j in range(HORIZON):
                    uj = v + acc
                    acc = acc + step
                    aj = uj * DT
                    bb = uj * DT / PACIFICA_WHEEL_BASE
                    gamma = -uj * curv[j] * DT
                    q = q + aj * r
                    pp = pp + aj
                    r = r + bb
                    b0 = b0 + aj * b1
                    b1 = b1 + bb * b2
                    b2 = b2 + DT
                    g0 = g0 + aj * g1
                    g1 = g1 + gamma
                x0 = ((e_lat + pp * e_head) + q * steer) + g0
                x1 = _wrap((e_head + r * steer) + g1)
                # x2 = wrap(steer) only enters as bq2 * x2 with bq2 = b2 * 0.0 = +0.0: a zero with the sign of
                # x2, which is the sign of steer while |steer| < pi / 2 (steering is clipped to pi / 3), so the
                # product is bit-identical with steer in place of x2 (saves sin, cos and atan2 per step)
                x2 = steer if abs(steer) < 1.5 else _wrap(steer + 0.0)
                bq0, bq1, bq2 = b0 * _Q0, b1 * _Q1, b2 * _Q2
                inv = -1 / (((bq0 * b0 + bq1 * b1) + bq2 * b2) + R_LAT)
                tail = (bq0 * x0 + bq1 * x1) + bq2 * x2
                rate = inv * tail
            # --- kinematic bicycle (kinematic_bicycle.propagate)
            a_new = ka * (accel - a) + a
            ideal_steer = dt * rate + steer
            steer_f = ks * (ideal_steer - steer) + steer
            steer_rate = (steer_f - steer) / dt
            out[p, t, 0] = x + (v * math.cos(h)) * dt
            out[p, t, 1] = y + (v * math.sin(h)) * dt
            out[p, t, 2] = (h + (v * tan_steer / PACIFICA_WHEEL_BASE) * dt + _PI) % _TWO_PI - _PI
            v_new = v + a_new * dt
            out[p, t, 3] = v_new
            out[p, t, 4] = 0.0
            s_new = min(max(steer + steer_rate * dt, -MAX_STEERING), MAX_STEERING)
            out[p, t, 7] = s_new
            tan_steer = math.tan(s_new)
            w_new = v_new * tan_steer / PACIFICA_WHEEL_BASE
            out[p, t, 9] = w_new
            out[p, t, 5] = a_new
            out[p, t, 6] = 0.0
            out[p, t, 10] = (w_new - omega) / dt
            out[p, t, 8] = steer_rate
    return out


@intrinsic
def _fma(typingctx, a, b, c):
    """Fused multiply-add (one rounding), as OpenBLAS's small-matrix kernels compute numpy's 3x3 matmul."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, nogil=True)
def relative_poses(poses: np.ndarray, x0: float, y0: float, c0: float, s0: float):
    """The entries of :func:`.trajectory_interpolation.relative_to_absolute`'s matrix product used there, for
    (N, T, 3) ego-frame poses and the origin (x0, y0, cos h0, sin h0): (x, y, m10, m00), each (N, T); the
    heading is ``arctan2(m10, m00)`` (left to numpy). Each entry is a 3-term dot product accumulated with
    FMAs in index order, which is what numpy's matmul (OpenBLAS) returns on this machine class; elsewhere the
    two differ by at most an ulp."""
    N, T = poses.shape[0], poses.shape[1]
    x = np.empty((N, T))
    y = np.empty((N, T))
    m10 = np.empty((N, T))
    m00 = np.empty((N, T))
    for n in range(N):
        for t in range(T):
            px, py, h = poses[n, t, 0], poses[n, t, 1], poses[n, t, 2]
            c, s = math.cos(h), math.sin(h)
            x[n, t] = _fma(x0, 1.0, _fma(-s0, py, c0 * px))
            y[n, t] = _fma(y0, 1.0, _fma(c0, py, s0 * px))
            m10[n, t] = _fma(y0, 0.0, _fma(c0, s, s0 * c))
            m00[n, t] = _fma(x0, 0.0, _fma(-s0, s, c0 * c))
    return x, y, m10, m00


@njit(inline="always")
def _round_trip(x, y, h):
    """:func:`..common.vehicle.footprint_round_trip` of one pose."""
    c, s = math.cos(h), math.sin(h)
    cx = x + REAR_AXLE_TO_CENTER * c
    cy = y + REAR_AXLE_TO_CENTER * s
    return cx + (-REAR_AXLE_TO_CENTER) * c, cy + (-REAR_AXLE_TO_CENTER) * s


@njit(cache=True, nogil=True)
def knots_to_grid(x, y, h, start, kt, qf, lo, hi):
    """:func:`.trajectory_interpolation.candidates_to_global_states` after the matrix product: knots (N, T)
    (global rear axle before the footprint round trip) plus the start pose (3,) as knot 0 at knot times kt
    (T + 1,) -> (N, Q, 3) states at query times qf (Q,), interpolated between knots lo and hi (Q,) with
    scipy's linear rule; headings unwrapped (np.unwrap) over the knots and wrapped to [-pi, pi)."""
    N, T = x.shape
    K = T + 1
    Q = qf.shape[0]
    out = np.empty((N, Q, 3))
    kx = np.empty(K)
    ky = np.empty(K)
    kh = np.empty(K)
    for n in range(N):
        kx[0], ky[0], kh[0] = start[0], start[1], start[2]
        for t in range(T):
            kx[t + 1], ky[t + 1] = _round_trip(x[n, t], y[n, t], h[n, t])
        # np.unwrap (period 2 pi, discont pi): corrections accumulated in order
        acc = 0.0
        prev = kh[0]
        for k in range(1, K):
            cur = h[n, k - 1]
            dd = cur - prev
            ddmod = (dd - (-_PI)) % _TWO_PI + (-_PI)
            if ddmod == -_PI and dd > 0:
                ddmod = _PI
            corr = ddmod - dd
            if abs(dd) < _PI:
                corr = 0.0
            acc = acc + corr if k > 1 else corr
            kh[k] = cur + acc
            prev = cur
        for q in range(Q):
            a, b = lo[q], hi[q]
            dt = kt[b] - kt[a]
            u = qf[q] - kt[a]
            xi = (kx[b] - kx[a]) / dt * u + kx[a]
            yi = (ky[b] - ky[a]) / dt * u + ky[a]
            hv = (kh[b] - kh[a]) / dt * u + kh[a]
            hv = (hv + _PI) % _TWO_PI - _PI
            out[n, q, 0], out[n, q, 1] = _round_trip(xi, yi, hv)
            out[n, q, 2] = hv
    return out
