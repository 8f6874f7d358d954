"""Comfort C (docs/pdms.md §9.6): six Savitzky-Golay based checks on the simulated series.

NAVSIM calls scipy's ``savgol_filter`` (mode "interp") with windows 41, 8 and 5, rounding to 8 decimals after
each stage and strict bounds. Every such filter is linear, so each is applied here as a precomputed
(T x T) matrix: the matrix scipy's filter applies to unit vectors, built here with numpy alone (importing
``scipy.signal`` costs seconds of start-up) by the same steps: least-squares window coefficients (LAPACK
gelsd, as ``savgol_coeffs``), the zero-padded convolution with scipy.ndimage's (anti)symmetric-weight
treatment of odd windows, and ``np.polyfit`` / ``np.polyval`` edge fits. The matrices are bit-identical to
scipy's (tests/scoring/test_comfort_savgol.py); results agree with direct filtering to ~1e-15, which the
8-decimal rounding absorbs. Vectorized over candidates.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..simulation.backend import Stage

LON_ACC = (-4.05, 2.40)
LAT_ACC = 4.89
JERK = 8.37
LON_JERK = 4.13
YAW_ACC = 1.93
YAW_RATE = 0.95


def savgol_window_coefficients(window: int, polyorder: int, deriv: int, delta: float) -> np.ndarray:
    """Convolution coefficients of a centred window (``scipy.signal.savgol_coeffs`` with use="conv")."""
    if deriv > polyorder:
        return np.zeros(window)
    half, rem = divmod(window, 2)
    pos = half - 0.5 if rem == 0 else half
    x = np.arange(-pos, window - pos, dtype=np.float64)[::-1]
    A = x ** np.arange(polyorder + 1, dtype=np.float64).reshape(-1, 1)
    y = np.zeros(polyorder + 1)
    y[deriv] = float(math.factorial(deriv)) / (delta**deriv)
    return np.linalg.lstsq(A, y, rcond=None)[0]


def _ndimage_weights(c: np.ndarray) -> np.ndarray:
    """The convolution weights as scipy.ndimage applies them: an odd filter whose halves agree within machine
    epsilon (symmetric, or antisymmetric) uses its first half's weights on both sides."""
    w = len(c)
    if w % 2 == 0:
        return c
    wc = c[::-1].copy()  # correlation weights
    h = w // 2
    eps = np.finfo(np.float64).eps
    for sign in (1.0, -1.0):
        if all(abs(wc[h + i] - sign * wc[h - i]) <= eps for i in range(1, h + 1)):
            for i in range(1, h + 1):
                wc[h + i] = sign * wc[h - i]
            break
    return wc[::-1]


def _polyder(p: np.ndarray, m: int) -> np.ndarray:
    """m-th derivative of polynomial coefficient columns p (highest power first), multiplying by the falling
    factors one at a time."""
    n = len(p)
    if m == 0:
        return p
    if n <= m:
        return np.zeros_like(p[:1])
    dp = p[:-m].copy()
    for k in range(m):
        dp *= np.arange(n - k - 1, m - k - 1, -1).reshape((n - m,) + (1,) * (p.ndim - 1))
    return dp


@lru_cache(maxsize=32)
def filter_matrix(n: int, window: int, polyorder: int, deriv: int, delta: float) -> np.ndarray:
    """F such that x @ F == savgol_filter(x, min(window, n), polyorder, deriv, delta, mode='interp') along the
    last axis: row r is the filtered unit vector e_r."""
    window = min(window, n)
    c = _ndimage_weights(savgol_window_coefficients(window, polyorder, deriv, delta))
    half = window // 2
    F = np.zeros((n, n))
    j = np.arange(n)
    for r in range(n):  # zero-padded convolution of e_r: output j takes c[j + half - r]
        k = j + half - r
        ok = (k >= 0) & (k < window)
        F[r, ok] = c[k[ok]]
    eye = np.eye(n)
    for w0, w1, i0, i1 in ((0, window, 0, half), (n - window, n, n - half, n)):  # polynomial fits at the edges
        edge = eye[:, w0:w1].swapaxes(-1, 0).reshape(w1 - w0, -1)
        poly = _polyder(np.polyfit(np.arange(0, w1 - w0), edge, polyorder), deriv)
        at = np.arange(i0 - w0, i1 - w0)
        F[:, i0:i1] = (np.polyval(poly, at.reshape(-1, 1)) / (delta**deriv)).T
    return F


def savgol(x: np.ndarray, window: int, polyorder: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky-Golay filter of ``x`` along its last axis (scipy ``savgol_filter``, mode 'interp')."""
    return x @ filter_matrix(x.shape[-1], window, polyorder, deriv, float(delta))


def phase_unwrap(h: np.ndarray) -> np.ndarray:
    """Headings [rad] (..., T) unwrapped along the last axis as nuPlan's ``phase_unwrap`` does."""
    two_pi = 2.0 * np.pi
    adj = np.zeros_like(h)
    adj[..., 1:] = np.cumsum(np.round(np.diff(h, axis=-1) / two_pi), axis=-1)
    return h - two_pi * adj


def all_within(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(...,) whether every value of the last axis lies strictly inside (lo, hi)."""
    return np.all((x > lo) & (x < hi), axis=-1)


def comfort_checks(states: np.ndarray) -> np.ndarray:
    """(P, T, 11) simulated states -> (P, 6) booleans (lon acc, lat acc, jerk, lon jerk, yaw acc, yaw rate)."""
    n_time = states.shape[1]
    t = np.arange(0, n_time).astype(np.float64) * 0.1
    dx = np.diff(t).mean()
    ax, ay = states[..., 5], states[..., 6]
    lon = np.round(savgol(ax, n_time, 2), 8)
    lat = np.round(savgol(ay, n_time, 2), 8)

    def jerk(a):
        smooth = np.round(savgol(a, 8, 2), 8)  # NAVSIM's inner acceleration smoothing keeps its default window 8
        return np.round(savgol(smooth, n_time, 2, 1, dx), 8)

    mag_jerk = jerk(np.hypot(ax, ay))
    lon_jerk = jerk(ax)
    uh = phase_unwrap(states[..., 2])
    yaw_acc = np.round(savgol(uh, 5, 3, 2, dx), 8)  # the yaw extractors ignore the caller's window: default 5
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


def comfort(states: np.ndarray) -> np.ndarray:
    """(P, T, 11) -> (P,) float 1.0 when all six checks pass, else 0.0."""
    return np.all(comfort_checks(states), axis=-1).astype(np.float64)


def comfort_compiled(states: np.ndarray) -> np.ndarray:
    """:func:`comfort` with the element-wise work compiled (:mod:`.kernels`: rounding, heading unwrap, strict
    bounds, no boolean temporaries); the filter products are the numpy path's own matmuls, so every value is
    the same. The lateral acceleration check is skipped where ay is 0 everywhere (the simulation's: zeros
    filter to zeros), and hypot(ax, 0) is |ax| exactly."""
    from .kernels import comfort_bounds, phase_unwrap, round8_

    n_time = states.shape[1]
    t = np.arange(0, n_time).astype(np.float64) * 0.1
    dx = np.diff(t).mean()
    ax, ay = states[..., 5], states[..., 6]
    has_lat = bool(ay.any())
    lon = savgol(ax, n_time, 2)
    lat = savgol(ay, n_time, 2) if has_lat else lon
    mag = np.hypot(ax, ay) if has_lat else np.abs(ax)
    mag_jerk = savgol(round8_(savgol(mag, 8, 2)), n_time, 2, 1, dx)
    lon_jerk = savgol(round8_(savgol(ax, 8, 2)), n_time, 2, 1, dx)
    uh = phase_unwrap(np.ascontiguousarray(states))
    yaw_acc = savgol(uh, 5, 3, 2, dx)
    yaw_rate = savgol(uh, 5, 2, 1, dx)
    bounds = np.array([LON_ACC[0], LON_ACC[1], LAT_ACC, JERK, LON_JERK, YAW_ACC, YAW_RATE])
    return comfort_bounds(lon, lat, mag_jerk, lon_jerk, yaw_acc, yaw_rate, bounds, has_lat)


class _NumpyComfort:
    comfort = staticmethod(comfort)


class _CompiledComfort:
    comfort = staticmethod(comfort_compiled)


#: comfort C, numpy and compiled (the same values)
COMFORT = Stage("comfort checks", numpy=_NumpyComfort, numba=_CompiledComfort)
