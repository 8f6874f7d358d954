"""NAVSIM v2.2 comfort: history comfort (HC) checks and the two-frame extended comfort (EC) (docs/pdms_v2.md).

v2.2's ``ego_is_comfortable`` differs from v1.1's (scoring/comfort.py): the longitudinal / lateral
accelerations are those of the box centre (rear-axle acceleration + d * (omega^2 + alpha) on x, d = 1.461 m,
as NAVSIM's ``get_acceleration_shifted`` writes it), smoothed with a window of 8 (not the whole series);
the jerks use a window of 15 for the derivative. EC compares four features of two overlapping series by
their RMS difference. Both reuse the exact Savitzky-Golay matrices of scoring/comfort.py.

Backend "numba": the filters are summed over their windows only (kernels_v2.sg_round8 / sg_within) and each
value is used only where every sum within a rigorous error bound of it rounds / compares the same; the other
rows (near a rounding or bound boundary, typically none to a few per cent) go through the numpy form.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ...common.vehicle import REAR_AXLE_TO_CENTER
from ...simulation.backend import Stage
from ..comfort import (
    JERK,
    LAT_ACC,
    LON_ACC,
    LON_JERK,
    YAW_ACC,
    YAW_RATE,
    all_within,
    filter_matrix,
    phase_unwrap,
    savgol,
)

#: EC thresholds (inclusive): RMS differences of acceleration, jerk, yaw rate, yaw acceleration
EC_ACCELERATION, EC_JERK, EC_YAW_RATE, EC_YAW_ACCEL = 0.7, 0.5, 0.1, 0.1
INTERVAL_S = 0.1
#: compiled band sums: a value counts as certain when everything within SG_TOL * sum |x_j F_jk| of it rounds
#: and compares the same (any summation order of n <= 64 products errs by less than 7.2e-15 times that sum)
SG_TOL = 2e-14


@lru_cache(maxsize=64)
def _band_filter(n: int, window: int, polyorder: int, deriv: int, delta: float):
    """The filter matrix of scoring.comfort.savgol as band data: (n, n) transposed matrix, and per output the
    row range [lo, hi) of its non-zero coefficients."""
    F = filter_matrix(n, window, polyorder, deriv, float(delta))
    nz = F != 0.0
    lo = nz.argmax(axis=0)
    hi = n - nz[::-1].argmax(axis=0)
    empty = ~nz.any(axis=0)
    lo[empty], hi[empty] = 0, 0
    return np.ascontiguousarray(F.T), lo.astype(np.int64), hi.astype(np.int64)


@lru_cache(maxsize=64)
def _padded_band(n: int, window: int, polyorder: int, deriv: int, delta: float):
    """The band of :func:`_band_filter` padded to one width W: (W, n) coefficients B[m, k] = F[start_k + m, k]
    (zero outside the band), the starts (n,), the column sums of |F| (n,) and [k0, k1, start of k0]: the
    outputs k0..k1-1 start at consecutive inputs (indices unsigned, for the compiled loops)."""
    ft, lo, hi = _band_filter(n, window, polyorder, deriv, delta)
    W = int((hi - lo).max()) if n else 0
    start = np.minimum(lo, n - W).astype(np.int64)
    B = np.zeros((W, n))
    for k in range(n):
        for m in range(W):
            j = start[k] + m
            if lo[k] <= j < hi[k]:
                B[m, k] = ft[k, j]
    rel = start - np.arange(n)  # the longest run of outputs whose band starts at k + off
    best = (0, 0, 0)
    k = 0
    while k < n:
        e = k
        while e < n and rel[e] == rel[k]:
            e += 1
        if e - k > best[1] - best[0]:
            best = (k, e, int(rel[k]))
        k = e
    k0, k1, off = best
    rng = np.array([k0, k1, k0 + off if k1 > k0 else 0], dtype=np.uint64)
    return B, start.astype(np.uint64), np.abs(ft).sum(axis=1), rng


def _time_delta(n_time: int) -> float:
    t = np.arange(0, n_time).astype(np.float64) * INTERVAL_S
    return float(np.diff(t).mean())


def _center_acc(ax, ay, w, al):
    """(ax, ay) of the box centre as NAVSIM's ``state_array_to_center_state_array``."""
    d = REAR_AXLE_TO_CENTER
    return (ax + d * w**2) + d * al, (ay + 0.0 * w**2) + 0.0 * al


def _jerk(acc: np.ndarray, dx: float) -> np.ndarray:
    smooth = np.round(savgol(acc, 8, 2), 8)
    return np.round(savgol(smooth, 15, 2, 1, dx), 8)


def _checks(heading, ax, ay, w, al) -> np.ndarray:
    """The six v2.2 checks from (P, T) channel arrays -> (P, 6) booleans."""
    dx = _time_delta(heading.shape[1])
    cax, cay = _center_acc(ax, ay, w, al)
    lon = np.round(savgol(cax, 8, 2), 8)
    lat = np.round(savgol(cay, 8, 2), 8)
    mag_jerk = _jerk(np.hypot(ax, ay), dx)
    lon_jerk = _jerk(cax, dx)
    uh = phase_unwrap(heading)
    yaw_acc = np.round(savgol(uh, 5, 3, 2, dx), 8)
    yaw_rate = np.round(savgol(uh, 5, 2, 1, dx), 8)
    return np.stack(
        [
            all_within(lon, *LON_ACC),
            all_within(lat, -LAT_ACC, LAT_ACC),
            all_within(mag_jerk, -JERK, JERK),
            all_within(lon_jerk, -LON_JERK, LON_JERK),
            all_within(yaw_acc, -YAW_ACC, YAW_ACC),
            all_within(yaw_rate, -YAW_RATE, YAW_RATE),
        ],
        axis=-1,
    )


CHANNELS = (2, 5, 6, 9, 10)  # heading, ax, ay, angular velocity, angular acceleration


def comfort_checks_v2(states: np.ndarray) -> np.ndarray:
    """(P, T, 11) -> (P, 6) booleans (lon acc, lat acc, jerk, lon jerk, yaw acc, yaw rate), v2.2 semantics."""
    return _checks(*(np.ascontiguousarray(states[..., c]) for c in CHANNELS))


def history_comfort_checks(history: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(H, 11) history + (P, T, 11) states -> (P, 6): :func:`comfort_checks_v2` of each candidate's series
    prefixed by the history, built channel by channel (no (P, H + T, 11) copy)."""
    P, T = states.shape[:2]
    H = len(history)
    chans = []
    for c in CHANNELS:
        x = np.empty((P, H + T))
        x[:, :H] = history[:, c]
        x[:, H:] = states[..., c]
        chans.append(x)
    return _checks(*chans)


def history_comfortable(history: np.ndarray, states: np.ndarray, backend: str = "numpy") -> np.ndarray:
    """(P,) bool: all six checks of :func:`history_comfort_checks` pass. Each check is evaluated only on the
    rows that passed the previous ones (every check is row-wise, so the answer is the same); backend "numba"
    decides each check with the compiled band sums where they are certain (module docstring)."""
    return COMFORT_V2(backend).history_comfortable(history, states)


def _history_comfortable_numpy(history: np.ndarray, states: np.ndarray) -> np.ndarray:
    """:func:`history_comfortable` in numpy, check after check on the rows still passing."""
    P, T = states.shape[:2]
    H = len(history)
    heading, ax, ay, w, al = (
        np.concatenate([np.broadcast_to(history[:, c], (P, H)), states[..., c]], axis=1) for c in CHANNELS
    )
    dx = _time_delta(H + T)
    alive = np.arange(P)
    cax, cay = _center_acc(ax, ay, w, al)
    steps = (
        lambda r: all_within(np.round(savgol(cax[r], 8, 2), 8), *LON_ACC),
        lambda r: all_within(np.round(savgol(cay[r], 8, 2), 8), -LAT_ACC, LAT_ACC),
        lambda r: all_within(_jerk(np.hypot(ax[r], ay[r]), dx), -JERK, JERK),
        lambda r: all_within(_jerk(cax[r], dx), -LON_JERK, LON_JERK),
        lambda r: all_within(np.round(savgol(phase_unwrap(heading[r]), 5, 3, 2, dx), 8), -YAW_ACC, YAW_ACC),
        lambda r: all_within(np.round(savgol(phase_unwrap(heading[r]), 5, 2, 1, dx), 8), -YAW_RATE, YAW_RATE),
    )
    for check in steps:
        if len(alive) == 0:
            break
        alive = alive[check(alive)]
    ok = np.zeros(P, dtype=bool)
    ok[alive] = True
    return ok


def _history_comfortable_compiled(history: np.ndarray, states: np.ndarray) -> np.ndarray:
    """:func:`history_comfortable` by kernels_v2.history_comfort_status, the uncertain rows by the numpy form."""
    if not len(states):
        return np.zeros(0, dtype=bool)
    from .kernels_v2 import history_comfort_status

    n = len(history) + states.shape[1]
    dx = _time_delta(n)
    bounds = np.array([LON_ACC[0], LON_ACC[1], LAT_ACC, JERK, LON_JERK, YAW_ACC, YAW_RATE])
    st = history_comfort_status(
        np.ascontiguousarray(history, dtype=np.float64),
        np.ascontiguousarray(states, dtype=np.float64),
        REAR_AXLE_TO_CENTER,
        _padded_band(n, 8, 2, 0, 1.0),
        _padded_band(n, 15, 2, 1, dx),
        _padded_band(n, 5, 3, 2, dx),
        _padded_band(n, 5, 2, 1, dx),
        bounds,
        SG_TOL,
    )
    ok = st == 1
    unsure = np.flatnonzero(st == 2)
    if len(unsure):
        ok[unsure] = _history_comfortable_numpy(history, states[unsure])
    return ok


def _ec_features(states: np.ndarray, dx: float):
    mag = np.hypot(states[..., 5], states[..., 6])
    acc = np.round(savgol(mag, 8, 2), 8)
    jerk = _jerk(mag, dx)
    uh = phase_unwrap(states[..., 2])
    yaw_rate = np.round(savgol(uh, 5, 2, 1, dx), 8)
    yaw_accel = np.round(savgol(uh, 5, 2, 2, dx), 8)
    return acc, jerk, yaw_rate, yaw_accel


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x**2, axis=1))


def two_frame_extended_comfort(
    current: np.ndarray, previous: np.ndarray, overlap_start: int, backend: str = "numpy"
) -> np.ndarray:
    """EC of (P, 41, 11) current simulated states against one (41, 11) previous-frame series: the states
    ``current[:, :-k]`` and ``previous[k:]`` (k = ``overlap_start``) cover the same absolute times.
    Returns (P,) float 1.0 / 0.0. Backend "numba": the same features, compiled where certain."""
    k = int(overlap_start)
    if not 0 < k < current.shape[1]:
        raise ValueError(f"two-frame extended comfort: overlap start {k} steps (frame gap / 0.1 s) out of range")
    cur = current[:, :-k]
    prev = np.ascontiguousarray(previous[k:][None])
    n = cur.shape[1]
    t = np.arange(n) * INTERVAL_S
    dx = float(np.diff(t).mean())
    return COMFORT_V2(backend).extended_comfort(current, previous, k, n, dx, _ec_features(prev, dx))


def _ec_numpy(current: np.ndarray, previous: np.ndarray, k: int, n: int, dx: float, prev) -> np.ndarray:
    """:func:`two_frame_extended_comfort` in numpy: the four criteria in turn, each on the rows that met the previous
    ones (all row-wise: the same answer). ``prev``: the previous frame's four features (1, n)."""
    p_acc, p_jerk, p_rate, p_yacc = prev
    cur = current[:, :-k]
    mag = np.hypot(cur[..., 5], cur[..., 6])
    heading = np.ascontiguousarray(cur[..., 2])
    alive = np.arange(len(cur))
    alive = alive[_rms(np.round(savgol(mag, 8, 2), 8) - p_acc) <= EC_ACCELERATION]
    if len(alive):
        uh = phase_unwrap(heading[alive])
        keep = _rms(np.round(savgol(uh, 5, 2, 1, dx), 8) - p_rate) <= EC_YAW_RATE
        alive, uh = alive[keep], uh[keep]
    if len(alive):
        keep = _rms(np.round(savgol(uh, 5, 2, 2, dx), 8) - p_yacc) <= EC_YAW_ACCEL
        alive = alive[keep]
    if len(alive):
        alive = alive[_rms(_jerk(mag[alive], dx) - p_jerk) <= EC_JERK]
    ok = np.zeros(len(cur), dtype=bool)
    ok[alive] = True
    return ok.astype(np.float64)


def _ec_fused(current: np.ndarray, previous: np.ndarray, k: int, n: int, dx: float, prev) -> np.ndarray:
    """:func:`two_frame_extended_comfort` by kernels_v2.extended_comfort_status, the uncertain rows by the numpy
    form."""
    if not len(current):
        return np.zeros(0)
    from .kernels_v2 import extended_comfort_status

    p_acc, p_jerk, p_rate, p_yacc = (np.ascontiguousarray(f[0]) for f in prev)
    st = extended_comfort_status(
        np.ascontiguousarray(current, dtype=np.float64),
        n,
        p_acc,
        p_jerk,
        p_rate,
        p_yacc,
        _padded_band(n, 8, 2, 0, 1.0),
        _padded_band(n, 15, 2, 1, dx),
        _padded_band(n, 5, 2, 1, dx),
        _padded_band(n, 5, 2, 2, dx),
        np.array([EC_ACCELERATION, EC_JERK, EC_YAW_RATE, EC_YAW_ACCEL]),
        SG_TOL,
    )
    ok = (st == 1).astype(np.float64)
    unsure = np.flatnonzero(st == 2)
    if len(unsure):
        ok[unsure] = _ec_numpy(current[unsure], previous, k, n, dx, prev)
    return ok


class _NumpyComfortV2:
    history_comfortable = staticmethod(_history_comfortable_numpy)
    extended_comfort = staticmethod(_ec_numpy)


class _CompiledComfortV2:
    history_comfortable = staticmethod(_history_comfortable_compiled)
    extended_comfort = staticmethod(_ec_fused)


#: v2.2's history comfort and two-frame extended comfort, numpy and compiled (the same answers)
COMFORT_V2 = Stage("HC / EC", numpy=_NumpyComfortV2, numba=_CompiledComfortV2)
