"""Stage A of the PDM score: submitted poses -> 41 global (x, y, heading) states on the 10 Hz grid.

Reproduces NAVSIM v1.1 ``pdm_score.transform_trajectory`` + ``get_trajectory_as_array`` (docs/pdms.md §3),
vectorized over candidates: ego-frame -> global through 3x3 homogeneous matrices, knot times as truncated
integer microseconds, query times ``int((s_k + start_s) * 1e6)`` clipped to the knot range, linear
interpolation with scipy ``interp1d``'s bracket and formula, headings unwrapped over the knots,
interpolated and wrapped with the principal value to [-pi, pi), and nuPlan's footprint round trips.
"""

from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from ..common.vehicle import footprint_round_trip
from .backend import Stage

NUM_STATES = 41  # 4 s at 0.1 s plus the current state
PROPOSAL_INTERVAL = 0.1


def principal_value(a: np.ndarray) -> np.ndarray:
    """nuPlan ``principal_value``: ((a + pi) mod 2 pi) - pi, range [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def _query_times_us(start_us: int) -> np.ndarray:
    start_s = start_us * 1e-6
    times_s = np.arange(0.0, 4.0 + PROPOSAL_INTERVAL, PROPOSAL_INTERVAL) + start_s
    return np.array([int(t * 1e6) for t in times_s], dtype=np.int64)


def interp_linear(knot_t: np.ndarray, values: np.ndarray, q: np.ndarray) -> np.ndarray:
    """scipy interp1d (linear) over the last axis of ``values`` (..., K) at knot times ``knot_t`` (K,), queried at
    times q (Q,) inside [knot_t[0], knot_t[-1]] (any one time unit)."""
    kt = knot_t.astype(np.float64)
    qf = q.astype(np.float64)
    j = np.clip(np.searchsorted(kt, qf, side="left"), 1, len(kt) - 1)
    lo, hi = j - 1, j
    slope = (values[..., hi] - values[..., lo]) / (kt[hi] - kt[lo])
    return slope * (qf - kt[lo]) + values[..., lo]


def _interpolate_states(knot_us: np.ndarray, x: np.ndarray, y: np.ndarray, h: np.ndarray, start_us: int) -> np.ndarray:
    """Knots (..., K) at times knot_us (K,) -> (..., 41, 3) rear-axle states on the 10 Hz query grid."""
    q = np.clip(_query_times_us(start_us), knot_us[0], knot_us[-1])
    xi = interp_linear(knot_us, x, q)
    yi = interp_linear(knot_us, y, q)
    hi = principal_value(interp_linear(knot_us, np.unwrap(h, axis=-1), q))
    # the interpolated EgoState is rebuilt from its rear axle, then read back (footprint round trip)
    xr, yr = footprint_round_trip(xi, yi, hi)
    return np.stack([xr, yr, hi], axis=-1)


def relative_to_absolute(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(N, T, 3) ego-frame poses -> global, as nuPlan ``relative_to_absolute_poses`` (matrix product)."""
    x0, y0, h0 = origin
    om = np.array([[np.cos(h0), -np.sin(h0), x0], [np.sin(h0), np.cos(h0), y0], [0.0, 0.0, 1.0]])
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    m = np.zeros(poses.shape[:-1] + (3, 3))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = c, -s, poses[..., 0]
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = s, c, poses[..., 1]
    m[..., 2, 2] = 1.0
    shape = m.shape
    out = np.matmul(om, m.reshape(-1, 3, 3)).reshape(shape)
    return np.stack([out[..., 0, 2], out[..., 1, 2], np.arctan2(out[..., 1, 0], out[..., 0, 0])], axis=-1)


def ego_start_pose(rear_axle: np.ndarray) -> np.ndarray:
    """``metric_cache.ego_state.rear_axle``: the log rear-axle pose after the footprint round trip."""
    x, y = footprint_round_trip(float(rear_axle[0]), float(rear_axle[1]), float(rear_axle[2]))
    return np.array([x, y, float(rear_axle[2])])


class _NumpyGrid:
    """Stage A in numpy: matrix products, footprint round trips, interpolation (the reference form)."""

    @staticmethod
    def global_states(candidates: np.ndarray, start: np.ndarray, knot_us: np.ndarray, start_us: int):
        """(N, T, 3) ego-frame poses, (3,) start pose, (T + 1,) knot times [us] -> ((N, 41, 3) global, None)."""
        n = len(candidates)
        absolute = relative_to_absolute(candidates.astype(np.float64), start)
        kx, ky = footprint_round_trip(absolute[..., 0], absolute[..., 1], absolute[..., 2])
        x = np.concatenate([np.full((n, 1), start[0]), kx], axis=1)
        y = np.concatenate([np.full((n, 1), start[1]), ky], axis=1)
        h = np.concatenate([np.full((n, 1), start[2]), absolute[..., 2]], axis=1)
        return _interpolate_states(knot_us, x, y, h, start_us), None


class _CompiledGrid:
    """Stage A in two compiled kernels (:func:`.kernels.relative_poses`, :func:`.kernels.knots_to_grid`)."""

    @staticmethod
    def global_states(candidates: np.ndarray, start: np.ndarray, knot_us: np.ndarray, start_us: int):
        """As :meth:`_NumpyGrid.global_states`, with the (sin, cos) (N, 41) of the headings."""
        from .kernels import knots_to_grid, relative_poses

        x0, y0, h0 = start
        poses = np.ascontiguousarray(candidates, dtype=np.float64)
        gx, gy, m10, m00 = relative_poses(poses, float(x0), float(y0), float(np.cos(h0)), float(np.sin(h0)))
        kt = knot_us.astype(np.float64)
        qf = np.clip(_query_times_us(start_us), knot_us[0], knot_us[-1]).astype(np.float64)
        j = np.clip(np.searchsorted(kt, qf, side="left"), 1, len(kt) - 1)
        out, sin, cos = knots_to_grid(gx, gy, np.arctan2(m10, m00), start, kt, qf, j - 1, j)
        return out, (sin, cos)


#: stage A, numpy and compiled (:class:`.backend.Stage`)
STAGE_A = Stage("stage A", numpy=_NumpyGrid, numba=_CompiledGrid)


def global_states_and_trig(
    candidates: np.ndarray, interval_s: float, ego_rear_axle: np.ndarray, start_us: int, backend: Optional[str] = None
) -> Tuple[np.ndarray, Optional[Tuple[np.ndarray, np.ndarray]]]:
    """(N, T, 3) ego-frame candidate poses at ``interval_s`` (first pose at t = interval_s) -> ((N, 41, 3) global,
    (sin, cos) (N, 41) of their headings where the backend's stage A computes them, else None).

    The current ego state (time ``start_us``) is prepended as knot 0, as NAVSIM does."""
    T = candidates.shape[1]
    start = ego_start_pose(ego_rear_axle)
    start_s = start_us * 1e-6
    offsets = np.arange(0.0, T * interval_s, interval_s) + interval_s
    # float32-style drift of arange can produce T+1 values; NAVSIM zips with the poses, so keep T
    offsets = (offsets + start_s)[:T]
    knot_us = np.concatenate([[start_us], [int(t * 1e6) for t in offsets]]).astype(np.int64)
    return STAGE_A(backend).global_states(candidates, start, knot_us, start_us)


def candidates_to_global_states(
    candidates: np.ndarray,
    interval_s: float,
    ego_rear_axle: np.ndarray,
    start_us: int,
    backend: str = "numpy",
    return_trig: bool = False,
):
    """(N, T, 3) ego-frame candidate poses at ``interval_s`` (first pose at t = interval_s) -> (N, 41, 3) global
    (:func:`global_states_and_trig`). ``backend`` "numba": the same steps in two compiled kernels;
    ``return_trig`` (numba only): also return the sines and cosines (N, 41) of the headings, as (poses, sin, cos).
    """
    poses, trig = global_states_and_trig(candidates, interval_s, ego_rear_axle, start_us, backend)
    return (poses, *trig) if return_trig and trig is not None else poses


def reference_to_global_states(reference: np.ndarray, start_us: int, interval_s: float = 0.1) -> np.ndarray:
    """(R, >=3) global reference states at ``start_us + i * interval`` -> (41, 3) global on the query grid."""
    R = len(reference)
    step_us = int(round(interval_s * 1e6))
    knot_us = start_us + step_us * np.arange(R, dtype=np.int64)
    kx, ky = footprint_round_trip(reference[:, 0], reference[:, 1], reference[:, 2])
    return _interpolate_states(knot_us, kx, ky, reference[:, 2].astype(np.float64), start_us)
