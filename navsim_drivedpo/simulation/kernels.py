"""numba kernels of the PDM simulation (backend ``"numba"``, :mod:`.backend`): the curvature smoother of the
LQR tracker's profile fit and the fused 40-step loop (LQR command + kinematic bicycle + ego box) per proposal.

Each kernel repeats the numpy path's operations in the same order (no fast-math, no contraction), so the
results are the numpy path's except where a libm function differs from numpy's own SIMD implementation
(``tan`` and ``atan2`` on AVX-512 builds of numpy, ``sin`` and ``cos`` too in numpy 1.23: at most an ulp, the
same spread as numpy across CPUs) and the two ulp-level shortcuts of :func:`simulate_boxes` (angle wraps
skipped below 1.5 rad, the box's lateral axis from the heading's own sine and cosine). A reference that turns
in place amplifies such an ulp (docs/pdms.md §14).
The profile fit's matrix products stay in numpy (BLAS). Compiled on first use and cached on disk
(``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core.extending import intrinsic

from ..common.vehicle import HALF_LENGTH, HALF_WIDTH, PACIFICA_WHEEL_BASE, REAR_AXLE_TO_CENTER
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
def profile_inputs(poses: np.ndarray, sin: np.ndarray, cos: np.ndarray):
    """(P, 41, 3) reference poses and the sines and cosines (P, 41) of their headings -> the element-wise inputs
    of :func:`.lqr_tracker.fit_profiles`: proj (P, 40) displacement along the heading and dh (P, 40) the
    wrapped heading differences (wrap(a) = atan2(sin a, cos a), taken as a itself below 1.5 rad: see
    :func:`_wrap_small`)."""
    P, K = poses.shape[0], poses.shape[1]
    proj = np.empty((P, K - 1))
    dh = np.empty((P, K - 1))
    for p in range(P):
        for k in range(K - 1):
            dx = poses[p, k + 1, 0] - poses[p, k, 0]
            dy = poses[p, k + 1, 1] - poses[p, k, 1]
            proj[p, k] = cos[p, k] * dx + sin[p, k] * dy
            dh[p, k] = _wrap_small(poses[p, k + 1, 2] - poses[p, k, 2])
    return proj, dh


@njit(cache=True, nogil=True)
def heading_trig(poses: np.ndarray):
    """Sines and cosines (P, 41) of the headings of (P, 41, 3) poses."""
    P, K = poses.shape[0], poses.shape[1]
    sin = np.empty((P, K))
    cos = np.empty((P, K))
    for p in range(P):
        for k in range(K):
            sin[p, k] = math.sin(poses[p, k, 2])
            cos[p, k] = math.cos(poses[p, k, 2])
    return sin, cos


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
def _mod_two_pi(a):
    """``a % (2 pi)`` with Python's / numpy's remainder: ``a`` itself where 0 <= a < 2 pi (fmod returns it there,
    no sign fix-up; + 0.0 makes a -0.0 the remainder's +0.0), else the remainder (fmod is a slow libm call)."""
    if 0.0 <= a < _TWO_PI:
        return a + 0.0
    return a % _TWO_PI


@njit(inline="always")
def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


_WRAP_FREE = 1.5  # |a| below this: wrap(a) is a itself up to its last bit (see simulate_boxes)


@njit(inline="always")
def _wrap_small(a):
    """``wrap(a)`` = atan2(sin a, cos a) for |a| >= _WRAP_FREE; ``a`` itself below (what the wrap returns there
    up to an ulp of a: sin, cos and atan2 are each within an ulp, and the angle is already principal)."""
    if abs(a) < _WRAP_FREE:
        return a
    return math.atan2(math.sin(a), math.cos(a))


@njit(inline="always")
def _boxes(out, cos, sin, p, t, x, y, c, s):
    """Ego box of the state (x, y, heading cos c, sin s) into out[p, t] (FL, RL, RR, FR, CENTER), as
    :func:`..scoring.ego_geometry.ego_coords`, with cos(h + pi/2), sin(h + pi/2) taken as -sin h, cos h."""
    cos[p, t] = c
    sin[p, t] = s
    cl, sl = -s, c
    cx = x + REAR_AXLE_TO_CENTER * c
    cy = y + REAR_AXLE_TO_CENTER * s
    out[p, t, 4, 0] = cx
    out[p, t, 4, 1] = cy
    out[p, t, 0, 0] = cx + ((HALF_WIDTH * cl) + (HALF_LENGTH * c))
    out[p, t, 0, 1] = cy + ((HALF_WIDTH * sl) + (HALF_LENGTH * s))
    out[p, t, 1, 0] = cx + ((HALF_WIDTH * cl) + (-HALF_LENGTH * c))
    out[p, t, 1, 1] = cy + ((HALF_WIDTH * sl) + (-HALF_LENGTH * s))
    out[p, t, 2, 0] = cx + ((-HALF_WIDTH * cl) + (-HALF_LENGTH * c))
    out[p, t, 2, 1] = cy + ((-HALF_WIDTH * sl) + (-HALF_LENGTH * s))
    out[p, t, 3, 0] = cx + ((-HALF_WIDTH * cl) + (HALF_LENGTH * c))
    out[p, t, 3, 1] = cy + ((-HALF_WIDTH * sl) + (HALF_LENGTH * s))


@njit(cache=True, nogil=True, boundscheck=False)
def simulate_boxes(
    poses: np.ndarray, ref_sin: np.ndarray, ref_cos: np.ndarray, v_prof: np.ndarray, k_prof: np.ndarray, start
):
    """:meth:`.lqr_tracker.BatchLQRTracker.command` then :func:`.kinematic_bicycle.propagate` for t = 1..40, one
    proposal at a time, fused with the ego boxes: (P, 41, 3) reference poses, their heading sines/cosines
    (P, 41), profiles (P, 40) and the (11,) start state -> states states (P, T, 11), box coordinates (P, T, 5, 2)
    and the heading cosines and sines (P, T), which the pose update needs anyway (4 fewer sin/cos per state).

    Two shortcuts leave the result within an ulp per operation of the numpy path's (as the libm / SIMD
    differences of ``tan`` and ``atan2`` do already): the LQR's two angle wraps are skipped where the angle is
    below 1.5 rad (_wrap_small: 6 of the 9 transcendental calls of a step), and the box's lateral axis is
    (-sin h, cos h) instead of (cos(h + pi/2), sin(h + pi/2)) (the sum h + pi/2 is itself rounded)."""
    P, T = poses.shape[0], poses.shape[1]
    n_prof = v_prof.shape[1]
    out = np.empty((P, T, 11))
    coords = np.empty((P, T, 5, 2))
    cos = np.empty((P, T))
    sin = np.empty((P, T))
    b_lon = HORIZON * DT
    inverse = -1 / (b_lon * Q_LON * b_lon + R_LON)
    dt = DT_MODEL
    ka = dt / (dt + ACCEL_TAU)
    ks = dt / (dt + STEERING_TAU)
    c0, s0 = math.cos(start[2]), math.sin(start[2])
    tan0 = math.tan(start[7])
    for p in range(P):
        for c in range(11):
            out[p, 0, c] = start[c]
        _boxes(coords, cos, sin, p, 0, start[0], start[1], c0, s0)
        tan_steer = tan0  # tan of the current steering angle, carried from the previous step
        ch, sh = c0, s0  # cos, sin of the current heading
        x, y, h, v = start[0], start[1], start[2], start[3]
        a, steer, omega = start[5], start[7], start[9]
        for t in range(1, T):
            k = t - 1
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
                e_head = _wrap_small(h - poses[p, k, 2])
                length = ridx - k
                accel = inverse * b_lon * Q_LON * (1.0 * v + 0.0 - v_ref)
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
                    gamma = -uj * (k_prof[p, k + j] if j < length else k_prof[p, ridx]) * DT
                    q = q + aj * r
                    pp = pp + aj
                    r = r + bb
                    b0 = b0 + aj * b1
                    b1 = b1 + bb * b2
                    b2 = b2 + DT
                    g0 = g0 + aj * g1
                    g1 = g1 + gamma
                x0 = ((e_lat + pp * e_head) + q * steer) + g0
                x1 = _wrap_small((e_head + r * steer) + g1)
                x2 = steer if abs(steer) < 1.5 else _wrap(steer + 0.0)  # enters times +0.0 only: bit-identical
                bq0, bq1, bq2 = b0 * _Q0, b1 * _Q1, b2 * _Q2
                inv = -1 / (((bq0 * b0 + bq1 * b1) + bq2 * b2) + R_LAT)
                tail = (bq0 * x0 + bq1 * x1) + bq2 * x2
                rate = inv * tail
            # --- kinematic bicycle (kinematic_bicycle.propagate)
            a_new = ka * (accel - a) + a
            ideal_steer = dt * rate + steer
            steer_f = ks * (ideal_steer - steer) + steer
            steer_rate = (steer_f - steer) / dt
            x_new = x + (v * ch) * dt
            y_new = y + (v * sh) * dt
            h_new = _mod_two_pi(h + (v * tan_steer / PACIFICA_WHEEL_BASE) * dt + _PI) - _PI
            v_new = v + a_new * dt
            s_new = min(max(steer + steer_rate * dt, -MAX_STEERING), MAX_STEERING)
            tan_steer = math.tan(s_new)
            w_new = v_new * tan_steer / PACIFICA_WHEEL_BASE
            out[p, t, 0] = x_new
            out[p, t, 1] = y_new
            out[p, t, 2] = h_new
            out[p, t, 3] = v_new
            out[p, t, 4] = 0.0
            out[p, t, 5] = a_new
            out[p, t, 6] = 0.0
            out[p, t, 7] = s_new
            out[p, t, 8] = steer_rate
            out[p, t, 9] = w_new
            out[p, t, 10] = (w_new - omega) / dt
            ch, sh = math.cos(h_new), math.sin(h_new)
            _boxes(coords, cos, sin, p, t, x_new, y_new, ch, sh)
            x, y, h, v = x_new, y_new, h_new, v_new
            a, steer, omega = a_new, s_new, w_new
    return out, coords, cos, sin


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
    FMAs in index order, which is what numpy's matmul returns where OpenBLAS runs FMA kernels (e.g. x86_64 with
    AVX2/FMA); elsewhere the two differ by at most an ulp."""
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
    scipy's linear rule; headings unwrapped (np.unwrap) over the knots and wrapped to [-pi, pi). Also returns
    the sines and cosines (N, Q) of the headings, which the round trip computes (the simulation's profile fit
    and tracker take them, :func:`profile_inputs`)."""
    N, T = x.shape
    K = T + 1
    Q = qf.shape[0]
    out = np.empty((N, Q, 3))
    sin = np.empty((N, Q))
    cos = np.empty((N, Q))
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
            ddmod = _mod_two_pi(dd - (-_PI)) + (-_PI)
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
            hv = _mod_two_pi(hv + _PI) - _PI
            c, s = math.cos(hv), math.sin(hv)
            cx = xi + REAR_AXLE_TO_CENTER * c
            cy = yi + REAR_AXLE_TO_CENTER * s
            out[n, q, 0] = cx + (-REAR_AXLE_TO_CENTER) * c
            out[n, q, 1] = cy + (-REAR_AXLE_TO_CENTER) * s
            out[n, q, 2] = hv
            sin[n, q] = s
            cos[n, q] = c
    return out, sin, cos
