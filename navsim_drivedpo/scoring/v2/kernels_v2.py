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


def segment_grid(lx: np.ndarray, ly: np.ndarray, reach: float, cell: float = 4.0):
    """A uniform grid over the polyline's bounding box grown by ``reach``: for every cell the segments whose
    bounding box grown by ``reach`` overlaps it (CSR: ``start`` (C + 1,), ``seg`` (K,)). Any point within
    ``reach`` of a segment lies in a cell that lists it."""
    x0, y0 = float(lx.min() - reach), float(ly.min() - reach)
    nx = int(np.floor((lx.max() + reach - x0) / cell)) + 1
    ny = int(np.floor((ly.max() + reach - y0) / cell)) + 1
    lists = [[] for _ in range(nx * ny)]
    for j in range(len(lx) - 1):
        i0 = int(np.floor((min(lx[j], lx[j + 1]) - reach - x0) / cell))
        i1 = int(np.floor((max(lx[j], lx[j + 1]) + reach - x0) / cell))
        k0 = int(np.floor((min(ly[j], ly[j + 1]) - reach - y0) / cell))
        k1 = int(np.floor((max(ly[j], ly[j + 1]) + reach - y0) / cell))
        for i in range(max(i0, 0), min(i1, nx - 1) + 1):
            for k in range(max(k0, 0), min(k1, ny - 1) + 1):
                lists[i * ny + k].append(j)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    start[1:] = np.cumsum([len(c) for c in lists])
    seg = np.array([j for c in lists for j in c], dtype=np.int64)
    return x0, y0, cell, nx, ny, start, seg


@njit(cache=True, nogil=True)
def lane_deviation_flags_grid(px, py, lx, ly, limit, amb, x0, y0, cell, nx, ny, start, seg):
    """:func:`lane_deviation_flags` with the segments of :func:`segment_grid` (built with reach limit + amb):
    a point whose cell lists no segment is farther than limit + amb from the whole polyline."""
    n = px.shape[0]
    out = np.ones(n, dtype=np.int8)
    lo, hi = limit - amb, limit + amb
    for i in range(n):
        fx = (px[i] - x0) / cell
        fy = (py[i] - y0) / cell
        if not (fx >= 0.0 and fy >= 0.0 and fx < nx and fy < ny):
            continue
        c = int(fx) * ny + int(fy)
        best = np.inf
        for q in range(start[c], start[c + 1]):
            j = seg[q]
            d = _seg_dist(px[i], py[i], lx[j], ly[j], lx[j + 1], ly[j + 1])
            if d < best:
                best = d
                if best < lo:
                    break
        if best < lo:
            out[i] = 0
        elif best <= hi:
            out[i] = 2
    return out
