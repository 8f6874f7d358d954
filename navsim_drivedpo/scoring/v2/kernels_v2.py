"""Compiled helpers of the v2 scorer (backend "numba"; imported only then).

``lane_deviation_flags``: for each point, whether its distance to a polyline is below / above a limit, with
GEOS's point-to-segment formula; points within ``amb`` of the limit are flagged ambiguous and re-checked
with shapely by the caller, so the decisions equal shapely's ``distance`` exactly.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(inline="always")
def _seg_dist(px, py, ax, ay, bx, by):
    if ax == bx and ay == by:
        return math.hypot(px - ax, py - ay)
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    r = ((px - ax) * dx + (py - ay) * dy) / len2
    if r <= 0.0:
        return math.hypot(px - ax, py - ay)
    if r >= 1.0:
        return math.hypot(px - bx, py - by)
    s = ((ay - py) * dx - (ax - px) * dy) / len2
    return abs(s) * math.sqrt(len2)


@njit(cache=True, nogil=True)
def lane_deviation_flags(px, py, lx, ly, limit, amb):
    """(N,) int8: 0 distance < limit - amb, 1 distance > limit + amb, 2 ambiguous. Points in (P, T) order:
    the scan starts at the previous point's nearest segment and stops once a segment is clearly within."""
    n = px.shape[0]
    nseg = lx.shape[0] - 1
    out = np.zeros(n, dtype=np.int8)
    start = 0
    lo = limit - amb
    for i in range(n):
        best = np.inf
        bj = start
        for k in range(nseg):
            j = start + k
            if j >= nseg:
                j -= nseg
            d = _seg_dist(px[i], py[i], lx[j], ly[j], lx[j + 1], ly[j + 1])
            if d < best:
                best = d
                bj = j
                if best < lo:
                    break
        start = bj
        if best < lo:
            out[i] = 0
        elif best > limit + amb:
            out[i] = 1
        else:
            out[i] = 2
    return out
