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


@njit(inline="always")
def _grid_flag(px, py, lx, ly, lo, hi, x0, y0, cell, nx, ny, start, seg):
    """0 distance < lo, 1 distance > hi, 2 in between, for one point (:func:`lane_deviation_flags_grid`)."""
    fx = (px - x0) / cell
    fy = (py - y0) / cell
    if not (fx >= 0.0 and fy >= 0.0 and fx < nx and fy < ny):
        return 1
    c = int(fx) * ny + int(fy)
    best = np.inf
    for q in range(start[c], start[c + 1]):
        j = seg[q]
        d = _seg_dist(px, py, lx[j], ly[j], lx[j + 1], ly[j + 1])
        if d < best:
            best = d
            if best < lo:
                break
    if best < lo:
        return 0
    if best <= hi:
        return 2
    return 1


@njit(cache=True, nogil=True)
def lane_deviation_flags_grid(px, py, lx, ly, limit, amb, x0, y0, cell, nx, ny, start, seg):
    """:func:`lane_deviation_flags` with the segments of :func:`segment_grid` (built with reach limit + amb):
    a point whose cell lists no segment is farther than limit + amb from the whole polyline."""
    n = px.shape[0]
    out = np.ones(n, dtype=np.int8)
    lo, hi = limit - amb, limit + amb
    for i in range(n):
        out[i] = _grid_flag(px[i], py[i], lx, ly, lo, hi, x0, y0, cell, nx, ny, start, seg)
    return out


@njit(cache=True, nogil=True, boundscheck=False)
def lane_keeping_status(centers, in_inter, need, lx, ly, limit, amb, x0, y0, cell, nx, ny, start, seg):
    """(P,) int8 lane keeping of the box centres (P, T, 2): steps in an intersection are skipped, a step
    farther than ``limit`` from the polyline counts up, any other resets; 0 once the count reaches ``need``,
    1 when it cannot any more (the remaining steps are too few) or never did, 2 when a step whose distance is
    within ``amb`` of the limit (:func:`_grid_flag` 2) came before the answer (the caller decides that row)."""
    P, T = centers.shape[0], centers.shape[1]
    lo, hi = limit - amb, limit + amb
    out = np.ones(P, dtype=np.int8)
    for p in range(P):
        count = 0
        for t in range(T):
            if count + (T - t) < need:  # even if every remaining step counted
                break
            if in_inter[p, t]:
                continue
            f = _grid_flag(centers[p, t, 0], centers[p, t, 1], lx, ly, lo, hi, x0, y0, cell, nx, ny, start, seg)
            if f == 2:
                out[p] = 2
                break
            count = count + 1 if f == 1 else 0
            if count >= need:
                out[p] = 0
                break
    return out


@njit(inline="always")
def _quad_separated(qx, qy, hx, hy, nx, ny, nl, nmin, nmax, margin):
    for k in range(nx.shape[0]):
        lo = np.inf
        hi = -np.inf
        for c in range(4):
            v = qx[c] * nx[k] + qy[c] * ny[k]
            lo = min(lo, v)
            hi = max(hi, v)
        m = margin * nl[k]
        if lo > nmax[k] + m or hi < nmin[k] - m:
            return True
    for e in range(2):
        ax = -(qy[e + 1] - qy[e])
        ay = qx[e + 1] - qx[e]
        lo = np.inf
        hi = -np.inf
        for c in range(4):
            v = qx[c] * ax + qy[c] * ay
            lo = min(lo, v)
            hi = max(hi, v)
        plo = np.inf
        phi = -np.inf
        for j in range(hx.shape[0]):
            v = hx[j] * ax + hy[j] * ay
            plo = min(plo, v)
            phi = max(phi, v)
        m = margin * math.sqrt(ax * ax + ay * ay)
        if lo > phi + m or hi < plo - m:
            return True
    return False


@njit(inline="always")
def _mn(a, b):
    return a if a < b else b


@njit(inline="always")
def _mx(a, b):
    return a if a > b else b


@njit(cache=True, nogil=True, boundscheck=False)
def tlc_pairs(coords, alive, steps, bounds, radius, ox, oy, hx, hy, nx, ny, nl, nmin, nmax, margin):
    """The (proposal, step) pairs of ``alive`` x ``steps`` that the v2 TLC must still test against one red
    polygon: box centre within ``radius`` (the box's circumradius and more) of the polygon's bounding box, the
    box's own bounds overlapping it (touching counts) and no separating axis (:func:`boxes_separated`: the
    hull's edge normals first, branch-free over the four corners, then the box's axes). Returns (proposal,
    step) index arrays, proposals in ``alive`` order, steps in ``steps`` order, as numpy's ``nonzero`` of the
    (A, S) mask."""
    na, ns = alive.shape[0], steps.shape[0]
    op = np.empty(na * ns, dtype=np.int64)
    ot = np.empty(na * ns, dtype=np.int64)
    qx = np.empty(4)
    qy = np.empty(4)
    bx0, by0, bx1, by1 = bounds[0], bounds[1], bounds[2], bounds[3]
    n = 0
    for a in range(na):
        p = alive[a]
        for s in range(ns):
            t = steps[s]
            cx, cy = coords[p, t, 4, 0], coords[p, t, 4, 1]
            if not (cx >= bx0 - radius and cx <= bx1 + radius and cy >= by0 - radius and cy <= by1 + radius):
                continue
            x0, y0, x1, y1 = coords[p, t, 0, 0], coords[p, t, 0, 1], coords[p, t, 1, 0], coords[p, t, 1, 1]
            x2, y2, x3, y3 = coords[p, t, 2, 0], coords[p, t, 2, 1], coords[p, t, 3, 0], coords[p, t, 3, 1]
            if not (
                _mn(_mn(x0, x1), _mn(x2, x3)) <= bx1
                and _mx(_mx(x0, x1), _mx(x2, x3)) >= bx0
                and _mn(_mn(y0, y1), _mn(y2, y3)) <= by1
                and _mx(_mx(y0, y1), _mx(y2, y3)) >= by0
            ):
                continue
            x0, y0, x1, y1 = x0 - ox, y0 - oy, x1 - ox, y1 - oy
            x2, y2, x3, y3 = x2 - ox, y2 - oy, x3 - ox, y3 - oy
            sep = False
            for k in range(nx.shape[0]):
                v0 = x0 * nx[k] + y0 * ny[k]
                v1 = x1 * nx[k] + y1 * ny[k]
                v2 = x2 * nx[k] + y2 * ny[k]
                v3 = x3 * nx[k] + y3 * ny[k]
                m = margin * nl[k]
                if _mn(_mn(v0, v1), _mn(v2, v3)) > nmax[k] + m or _mx(_mx(v0, v1), _mx(v2, v3)) < nmin[k] - m:
                    sep = True
                    break
            if sep:
                continue
            qx[0], qx[1], qx[2], qx[3] = x0, x1, x2, x3
            qy[0], qy[1], qy[2], qy[3] = y0, y1, y2, y3
            if _quad_separated(qx, qy, hx, hy, nx[:0], ny[:0], nl[:0], nmin[:0], nmax[:0], margin):
                continue  # the box's own axes (the hull's were tried above)
            op[n] = p
            ot[n] = t
            n += 1
    return op[:n], ot[:n]


@njit(cache=True, nogil=True, boundscheck=False)
def boxes_separated(quads, ox, oy, hx, hy, nx, ny, nl, nmin, nmax, margin):
    """(N,) bool: the quadrilateral ``quads[i]`` (4, 2) provably does not touch the polygon whose convex hull
    has the vertices (hx, hy) (relative to the origin (ox, oy)) and edge normals (nx, ny) (lengths nl) with the
    hull's projections [nmin, nmax] on them. Separating axes: the normals of the quad's first two edges and the hull's
    edge normals; a pair counts as separated only with a gap above ``margin`` times the axis length (any axis
    is a valid proof for any shapes: each lies within the span of its vertices' projections)."""
    n = quads.shape[0]
    out = np.zeros(n, dtype=np.bool_)
    qx = np.empty(4)
    qy = np.empty(4)
    for i in range(n):
        for c in range(4):
            qx[c] = quads[i, c, 0] - ox
            qy[c] = quads[i, c, 1] - oy
        out[i] = _quad_separated(qx, qy, hx, hy, nx, ny, nl, nmin, nmax, margin)
    return out


# --- Savitzky-Golay filters as band sums (comfort_v2.py). The numpy path multiplies by the (n, n) filter matrix
# (BLAS, whose summation order depends on the shapes); here each output sums only its window's non-zero
# coefficients. Both differ from the exact sum by at most gamma_n * sum |x_j F_jk| (n <= 64: < 7.2e-15 times
# that sum), so a value whose 8-decimal rounding (or strict bound test) is the same for everything within
# ``tol * sum |x_j F_jk|`` of it is decided as the numpy path decides it; any other row is flagged ambiguous and
# the caller decides it with the numpy path.
@njit(inline="always")
def _band(x, i, ft, lo, hi, k):
    s = 0.0
    a = 0.0
    for j in range(lo[k], hi[k]):
        v = x[i, j] * ft[k, j]
        s += v
        a += abs(v)
    return s, a


@njit(inline="always")
def _round8_sure(v, a, tol):
    """(np.round(v, 8), True) when every value within tol * a of v rounds the same (rint of v * 1e8 away from
    a half-integer by more than the spread), else (_, False)."""
    z = v * 1e8
    f = np.rint(z)
    e = (tol * a) * 1e8 + abs(z) * 5e-16 + 1e-300
    return f / 1e8, abs(z - f) < 0.5 - e


@njit(cache=True, nogil=True, boundscheck=False)
def sg_round8(x, ft, lo, hi, tol):
    """(R, n) rows of ``x`` filtered with ``ft`` (the filter matrix transposed, output k summing j in
    [lo[k], hi[k])) and rounded to 8 decimals; (R,) bool: the row's rounding is not certain."""
    R, n = x.shape[0], ft.shape[0]
    out = np.empty((R, n))
    amb = np.zeros(R, dtype=np.bool_)
    for i in range(R):
        for k in range(n):
            v, a = _band(x, i, ft, lo, hi, k)
            r, ok = _round8_sure(v, a, tol)
            out[i, k] = r
            if not ok:
                amb[i] = True
    return out, amb


@njit(cache=True, nogil=True, boundscheck=False)
def sg_within(x, ft, lo, hi, blo, bhi, tol):
    """(R,) int8 for rows of ``x``: whether lo < round(filtered, 8) < hi holds for every output: 1 yes, 0 no, 2
    not certain. Stops at the first output that fails for sure."""
    R, n = x.shape[0], ft.shape[0]
    out = np.ones(R, dtype=np.int8)
    for i in range(R):
        for k in range(n):
            v, a = _band(x, i, ft, lo, hi, k)
            d = tol * a + 1e-8 + abs(v) * 5e-16  # round(v, 8) is within 0.5e-8 + |v| 2^-52 of v
            if v - blo > d and bhi - v > d:
                continue
            if v < blo - d or v > bhi + d:
                out[i] = 0
                break
            r, ok = _round8_sure(v, a, tol)
            if not ok:
                out[i] = 2
            elif not (r > blo and r < bhi):
                out[i] = 0
                break
    return out


@njit(inline="always")
def _series_filter(x, B, lo, cs, rng, s, a):
    """s = the band sums of one series (B (W, n): padded band of each output k, starting at input lo[k]; lo and
    rng = [k0, k1, lo[k0]] unsigned), all outputs at once (independent sums: no dependency chain across taps);
    a = max |x| * sum_j |F_jk|, a bound of sum_j |x_j F_jk| (NaN for a non-finite series)."""
    W, n = B.shape[0], B.shape[1]
    mx = 0.0
    for j in range(x.shape[0]):
        v = abs(x[j])
        if not v <= mx:
            mx = v
    for k in range(n):
        s[k] = 0.0
    # outputs k0..k1-1 start at input start0 + (k - k0): contiguous, and unsigned indices (no negative-index
    # wrap-around test) let LLVM vectorize the loop; every output still sums its taps in order m = 0..W-1
    k0, k1, start0 = rng[0], rng[1], rng[2]
    for m in range(W):
        mu = np.uint64(m)
        base = start0 + mu
        for k in range(k0):
            s[k] += x[lo[k] + mu] * B[mu, k]
        for q in range(k1 - k0):
            s[k0 + q] += x[base + q] * B[mu, k0 + q]
        for k in range(k1, np.uint64(n)):
            s[k] += x[lo[k] + mu] * B[mu, k]
    for k in range(n):
        a[k] = mx * cs[k]


@njit(inline="always")
def _series_within(x, B, lo, cs, rng, blo, bhi, tol, s, a):
    """sg_within of one series: 0 fails for sure, 1 passes for sure, 2 not certain."""
    _series_filter(x, B, lo, cs, rng, s, a)
    st = 1
    for k in range(B.shape[1]):
        v = s[k]
        d = tol * a[k] + 1e-8 + abs(v) * 5e-16
        if v - blo > d and bhi - v > d:
            continue
        if v < blo - d or v > bhi + d:
            return 0
        r, ok = _round8_sure(v, a[k], tol)
        if not ok:
            st = 2
        elif not (r > blo and r < bhi):
            return 0
    return st


@njit(inline="always")
def _series_round8(x, B, lo, cs, rng, tol, out, s, a):
    """out = R8(SG(x)) of one series; False when some rounding is not certain."""
    _series_filter(x, B, lo, cs, rng, s, a)
    sure = True
    for k in range(B.shape[1]):
        r, ok = _round8_sure(s[k], a[k], tol)
        out[k] = r
        sure = sure and ok
    return sure


@njit(inline="always")
def _unwrap_step(dh, two_pi):
    """np.rint(dh / 2 pi): 0 for |dh| < 3 (the quotient is below 0.48), without the division."""
    if abs(dh) < 3.0:
        return 0.0
    return np.rint(dh / two_pi)


@njit(cache=True, nogil=True, boundscheck=False)
def history_comfort_status(hist, states, d, b8, b15, bya, byr, bounds, tol):
    """(P,) int8 of comfort_v2.history_comfortable per candidate: 1 all six checks pass for sure, 0 some check
    fails for sure, 2 not certain. Series: ``hist`` (H, 11) followed by ``states[i]`` (T, 11); the element-wise
    parts as numpy computes them (box-centre acceleration (a_x + d w^2) + d alpha, hypot, the heading unwrap
    with its cumulative sum in order), the filters as band sums (each b: padded band (W, n), band start (n,),
    sum |F_jk| (n,), [k0, k1, off]: outputs k0..k1-1 start at k + off) of the 8-window smoothing, the 15-window
    jerk derivative, the yaw acceleration and yaw rate filters). ``bounds``: lon acc lo, hi, lat acc, jerk,
    lon jerk, yaw acc, yaw rate.

    The checks are row-wise and all must pass, so their order is free: lon acc (fails most often), lon jerk
    (whose inner smoothing is the lon acc filter's own sums, rounded), yaw acc, yaw rate, lat acc (a series of
    zeros filters to zeros: passes, not computed), jerk (hypot(a_x, 0) = |a_x| exactly); the row stops at the
    first certain failure."""
    P, T = states.shape[0], states.shape[1]
    H = hist.shape[0]
    n = H + T
    two_pi = 2.0 * np.pi
    ax = np.empty(n)
    ay = np.empty(n)
    cax = np.empty(n)
    cay = np.empty(n)
    mag = np.empty(n)
    uh = np.empty(n)
    sm = np.empty(n)
    s = np.empty(n)
    a = np.empty(n)
    out = np.empty(P, dtype=np.int8)
    for i in range(P):
        adj = 0.0
        prev = 0.0
        lat_zero = True
        for j in range(n):
            if j < H:
                h, a_x, a_y, w, al = hist[j, 2], hist[j, 5], hist[j, 6], hist[j, 9], hist[j, 10]
            else:
                t = j - H
                h, a_x, a_y = states[i, t, 2], states[i, t, 5], states[i, t, 6]
                w, al = states[i, t, 9], states[i, t, 10]
            ax[j] = a_x
            ay[j] = a_y
            cax[j] = (a_x + d * (w * w)) + d * al
            cay[j] = (a_y + 0.0 * (w * w)) + 0.0 * al
            if cay[j] != 0.0:
                lat_zero = False
            if j == 0:
                uh[j] = h - two_pi * 0.0
            else:
                r = _unwrap_step(h - prev, two_pi)
                adj = adj + r if j > 1 else r
                uh[j] = h - two_pi * adj
            prev = h
        st = _series_within(cax, b8[0], b8[1], b8[2], b8[3], bounds[0], bounds[1], tol, s, a)
        if st != 0:  # lon jerk: s, a still hold the lon acc sums (a passing row computed every output)
            sure = True
            for k in range(n):
                r, ok = _round8_sure(s[k], a[k], tol)
                sm[k] = r
                sure = sure and ok
            c = _series_within(sm, b15[0], b15[1], b15[2], b15[3], -bounds[4], bounds[4], tol, s, a) if sure else 2
            st = 0 if c == 0 else max(st, c)
        if st != 0:
            c = _series_within(uh, bya[0], bya[1], bya[2], bya[3], -bounds[5], bounds[5], tol, s, a)
            st = 0 if c == 0 else max(st, c)
        if st != 0:
            c = _series_within(uh, byr[0], byr[1], byr[2], byr[3], -bounds[6], bounds[6], tol, s, a)
            st = 0 if c == 0 else max(st, c)
        if st != 0 and not lat_zero:
            c = _series_within(cay, b8[0], b8[1], b8[2], b8[3], -bounds[2], bounds[2], tol, s, a)
            st = 0 if c == 0 else max(st, c)
        if st != 0:
            for j in range(n):
                mag[j] = abs(ax[j]) if ay[j] == 0.0 else math.hypot(ax[j], ay[j])
            c = 2
            if _series_round8(mag, b8[0], b8[1], b8[2], b8[3], tol, sm, s, a):
                c = _series_within(sm, b15[0], b15[1], b15[2], b15[3], -bounds[3], bounds[3], tol, s, a)
            st = 0 if c == 0 else max(st, c)
        out[i] = st
    return out


@njit(inline="always")
def _rms_within(f, p, n, thr):
    """sqrt(mean((f - p)^2)) <= thr as numpy decides it: 1 / 0 for sure, 2 when the mean is within a relative
    1e-10 of thr^2 (numpy's pairwise sum of these n <= 64 non-negative squares differs from this sequential
    one by a relative 1.5e-14 at most)."""
    ss = 0.0
    for j in range(n):
        e = f[j] - p[j]
        ss += e * e
    m = ss / n
    t2 = thr * thr
    if m < t2 * (1.0 - 1e-10):
        return 1
    if m > t2 * (1.0 + 1e-10):
        return 0
    return 2


@njit(cache=True, nogil=True, boundscheck=False)
def extended_comfort_status(cur, n, p_acc, p_jerk, p_rate, p_yacc, b8, b15, byr, bya, thr, tol):
    """(P,) int8 of comfort_v2.two_frame_extended_comfort on the first ``n`` states of each ``cur[i]``: 1 all
    four RMS criteria hold for sure, 0 one fails for sure, 2 not certain. Features as there (hypot(a_x, a_y),
    the heading unwrap in order, the filters as band sums, each rounding certain or the row uncertain);
    ``thr``: acceleration, jerk, yaw rate, yaw acceleration thresholds. Criteria in numpy's order, the row stops
    at the first certain failure."""
    P = cur.shape[0]
    two_pi = 2.0 * np.pi
    mag = np.empty(n)
    uh = np.empty(n)
    acc = np.empty(n)
    f = np.empty(n)
    s = np.empty(n)
    a = np.empty(n)
    out = np.empty(P, dtype=np.int8)
    for i in range(P):
        adj = 0.0
        for j in range(n):
            a_x, a_y, h = cur[i, j, 5], cur[i, j, 6], cur[i, j, 2]
            mag[j] = abs(a_x) if a_y == 0.0 else math.hypot(a_x, a_y)
            if j == 0:
                uh[j] = h - two_pi * 0.0
            else:
                r = _unwrap_step(h - cur[i, j - 1, 2], two_pi)
                adj = adj + r if j > 1 else r
                uh[j] = h - two_pi * adj
        acc_sure = _series_round8(mag, b8[0], b8[1], b8[2], b8[3], tol, acc, s, a)
        st = _rms_within(acc, p_acc, n, thr[0]) if acc_sure else 2
        if st != 0:
            c = 2
            if _series_round8(uh, byr[0], byr[1], byr[2], byr[3], tol, f, s, a):
                c = _rms_within(f, p_rate, n, thr[2])
            st = 0 if c == 0 else max(st, c)
        if st != 0:
            c = 2
            if _series_round8(uh, bya[0], bya[1], bya[2], bya[3], tol, f, s, a):
                c = _rms_within(f, p_yacc, n, thr[3])
            st = 0 if c == 0 else max(st, c)
        if st != 0:
            c = 2
            if acc_sure and _series_round8(acc, b15[0], b15[1], b15[2], b15[3], tol, f, s, a):
                c = _rms_within(f, p_jerk, n, thr[1])
            st = 0 if c == 0 else max(st, c)
        out[i] = st
    return out
