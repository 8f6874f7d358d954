"""NAVSIM v2.2 comfort: history comfort (HC) checks and the two-frame extended comfort (EC) (docs/pdms_v2.md).

v2.2's ``ego_is_comfortable`` differs from v1.1's (scoring/comfort.py): the longitudinal / lateral
accelerations are those of the box centre (rear-axle acceleration + d * (omega^2 + alpha) on x, d = 1.461 m,
as NAVSIM's ``get_acceleration_shifted`` writes it), smoothed with a window of 8 (not the whole series);
the jerks use a window of 15 for the derivative. EC compares four features of two overlapping series by
their RMS difference. Both reuse the exact Savitzky-Golay matrices of scoring/comfort.py.
"""

from __future__ import annotations

import numpy as np

from ...common.vehicle import REAR_AXLE_TO_CENTER
from ..comfort import JERK, LAT_ACC, LON_ACC, LON_JERK, YAW_ACC, YAW_RATE, _phase_unwrap, _sg, _within

#: EC thresholds (inclusive): RMS differences of acceleration, jerk, yaw rate, yaw acceleration
EC_ACCELERATION, EC_JERK, EC_YAW_RATE, EC_YAW_ACCEL = 0.7, 0.5, 0.1, 0.1
INTERVAL_S = 0.1


def _time_delta(n_time: int) -> float:
    t = np.arange(0, n_time).astype(np.float64) * INTERVAL_S
    return float(np.diff(t).mean())


def _center_acc(ax, ay, w, al):
    """(ax, ay) of the box centre as NAVSIM's ``state_array_to_center_state_array``."""
    d = REAR_AXLE_TO_CENTER
    return (ax + d * w**2) + d * al, (ay + 0.0 * w**2) + 0.0 * al


def _jerk(acc: np.ndarray, dx: float) -> np.ndarray:
    smooth = np.round(_sg(acc, 8, 2), 8)
    return np.round(_sg(smooth, 15, 2, 1, dx), 8)


def _checks(heading, ax, ay, w, al) -> np.ndarray:
    """The six v2.2 checks from (P, T) channel arrays -> (P, 6) booleans."""
    dx = _time_delta(heading.shape[1])
    cax, cay = _center_acc(ax, ay, w, al)
    lon = np.round(_sg(cax, 8, 2), 8)
    lat = np.round(_sg(cay, 8, 2), 8)
    mag_jerk = _jerk(np.hypot(ax, ay), dx)
    lon_jerk = _jerk(cax, dx)
    uh = _phase_unwrap(heading)
    yaw_acc = np.round(_sg(uh, 5, 3, 2, dx), 8)
    yaw_rate = np.round(_sg(uh, 5, 2, 1, dx), 8)
    return np.stack(
        [
            _within(lon, *LON_ACC),
            _within(lat, -LAT_ACC, LAT_ACC),
            _within(mag_jerk, -JERK, JERK),
            _within(lon_jerk, -LON_JERK, LON_JERK),
            _within(yaw_acc, -YAW_ACC, YAW_ACC),
            _within(yaw_rate, -YAW_RATE, YAW_RATE),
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


def history_comfortable(history: np.ndarray, states: np.ndarray) -> np.ndarray:
    """(P,) bool: all six checks of :func:`history_comfort_checks` pass. Each check is evaluated only on the
    rows that passed the previous ones (every check is row-wise, so the answer is the same)."""
    P, T = states.shape[:2]
    H = len(history)
    heading, ax, ay, w, al = (
        np.concatenate([np.broadcast_to(history[:, c], (P, H)), states[..., c]], axis=1) for c in CHANNELS
    )
    dx = _time_delta(H + T)
    alive = np.arange(P)
    cax, cay = _center_acc(ax, ay, w, al)
    steps = (
        lambda r: _within(np.round(_sg(cax[r], 8, 2), 8), *LON_ACC),
        lambda r: _within(np.round(_sg(cay[r], 8, 2), 8), -LAT_ACC, LAT_ACC),
        lambda r: _within(_jerk(np.hypot(ax[r], ay[r]), dx), -JERK, JERK),
        lambda r: _within(_jerk(cax[r], dx), -LON_JERK, LON_JERK),
        lambda r: _within(np.round(_sg(_phase_unwrap(heading[r]), 5, 3, 2, dx), 8), -YAW_ACC, YAW_ACC),
        lambda r: _within(np.round(_sg(_phase_unwrap(heading[r]), 5, 2, 1, dx), 8), -YAW_RATE, YAW_RATE),
    )
    for check in steps:
        if len(alive) == 0:
            break
        alive = alive[check(alive)]
    ok = np.zeros(P, dtype=bool)
    ok[alive] = True
    return ok


def _ec_features(states: np.ndarray, dx: float):
    mag = np.hypot(states[..., 5], states[..., 6])
    acc = np.round(_sg(mag, 8, 2), 8)
    jerk = _jerk(mag, dx)
    uh = _phase_unwrap(states[..., 2])
    yaw_rate = np.round(_sg(uh, 5, 2, 1, dx), 8)
    yaw_accel = np.round(_sg(uh, 5, 2, 2, dx), 8)
    return acc, jerk, yaw_rate, yaw_accel


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x**2, axis=1))


def two_frame_extended_comfort(current: np.ndarray, previous: np.ndarray, overlap_start: int) -> np.ndarray:
    """EC of (P, 41, 11) current simulated states against one (41, 11) previous-frame series: the states
    ``current[:, :-k]`` and ``previous[k:]`` (k = ``overlap_start``) cover the same absolute times.
    Returns (P,) float 1.0 / 0.0."""
    k = int(overlap_start)
    if not 0 < k < current.shape[1]:
        raise ValueError(f"two-frame extended comfort: overlap start {k} steps (frame gap / 0.1 s) out of range")
    cur = current[:, :-k]
    prev = np.ascontiguousarray(previous[k:][None])
    n = cur.shape[1]
    t = np.arange(n) * INTERVAL_S
    dx = float(np.diff(t).mean())
    p_acc, p_jerk, p_rate, p_yacc = _ec_features(prev, dx)
    mag = np.hypot(cur[..., 5], cur[..., 6])
    heading = np.ascontiguousarray(cur[..., 2])
    alive = np.arange(len(cur))
    # the four criteria in turn, each on the rows that met the previous ones (all row-wise: same answer)
    alive = alive[_rms(np.round(_sg(mag, 8, 2), 8) - p_acc) <= EC_ACCELERATION]
    if len(alive):
        uh = _phase_unwrap(heading[alive])
        keep = _rms(np.round(_sg(uh, 5, 2, 1, dx), 8) - p_rate) <= EC_YAW_RATE
        alive, uh = alive[keep], uh[keep]
    if len(alive):
        keep = _rms(np.round(_sg(uh, 5, 2, 2, dx), 8) - p_yacc) <= EC_YAW_ACCEL
        alive = alive[keep]
    if len(alive):
        alive = alive[_rms(_jerk(mag[alive], dx) - p_jerk) <= EC_JERK]
    ok = np.zeros(len(cur), dtype=bool)
    ok[alive] = True
    return ok.astype(np.float64)
