"""numba kernels of the scorer (backend ``"numba"``, :mod:`..simulation.backend`): the
collision / TTC broad phase with its separating-axis test, the map raster look-up and the ego-area bit tests.

Each kernel repeats the numpy path's arithmetic in the same order (no fast-math), so it returns the same
numbers; what numpy leaves to shapely (GEOS) stays with shapely: SAT margins within 1e-7 m of touching and
points in raster cells that a polygon boundary touches are returned to the caller, which decides them with
shapely exactly as the numpy path does. Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..common.vehicle import HALF_LENGTH, HALF_WIDTH

HIT, AMBIGUOUS_PAIR = 1, 2  # kinds of the contact records of :func:`contact_pairs`
CHUNK = 8  # steps per bounding box of the broad phase


@njit(inline="always")
def _obb_margin(tx, ty, ecos, esin, ocos, osin, ohl, ohw):
    """:func:`.collisions._obb_margin` for one pair (tx, ty: object minus ego centre)."""
    c_uu = abs(ecos * ocos + esin * osin)
    c_uv = abs(-ecos * osin + esin * ocos)
    m = (HALF_LENGTH + ohl * c_uu + ohw * c_uv) - abs(tx * ecos + ty * esin)
    m = min(m, (HALF_WIDTH + ohl * c_uv + ohw * c_uu) - abs(-tx * esin + ty * ecos))
    m = min(m, (ohl + HALF_LENGTH * c_uu + HALF_WIDTH * c_uv) - abs(tx * ocos + ty * osin))
    m = min(m, (ohw + HALF_LENGTH * c_uv + HALF_WIDTH * c_uu) - abs(-tx * osin + ty * ocos))
    return m


@njit(inline="always")
def _centre(coords, dxx, dxy, dt, shifted, p, t):
    """Ego box centre (coords[..., 4, :]), translated by (dxx, dxy) * dt when ``shifted`` (as the numpy path's
    ``coords[:, :, 4] + dxy * dt``)."""
    if shifted:
        return coords[p, t, 4, 0] + dxx[p, t] * dt, coords[p, t, 4, 1] + dxy[p, t] * dt
    return coords[p, t, 4, 0], coords[p, t, 4, 1]


@njit(inline="always")
def _chunk_boxes(x, y, valid, out):
    """Bounding boxes (xmin, xmax, ymin, ymax) of the valid points (T,) per chunk of CHUNK steps into out[c] and
    of all of them into out[-1]; empty boxes are (inf, -inf, inf, -inf)."""
    T = x.shape[0]
    nch = out.shape[0] - 1
    w0, w1, w2, w3 = np.inf, -np.inf, np.inf, -np.inf
    for c in range(nch):
        a0, a1, b0, b1 = np.inf, -np.inf, np.inf, -np.inf
        for t in range(c * CHUNK, min(T, (c + 1) * CHUNK)):
            if valid[t]:
                a0 = min(a0, x[t])
                a1 = max(a1, x[t])
                b0 = min(b0, y[t])
                b1 = max(b1, y[t])
        out[c, 0], out[c, 1], out[c, 2], out[c, 3] = a0, a1, b0, b1
        w0, w1, w2, w3 = min(w0, a0), max(w1, a1), min(w2, b0), max(w3, b1)
    out[nch, 0], out[nch, 1], out[nch, 2], out[nch, 3] = w0, w1, w2, w3


@njit(inline="always")
def _overlap(a, b, lim):
    """Boxes a, b (xmin, xmax, ymin, ymax) closer than lim on both axes."""
    return (a[0] <= b[1] + lim) and (a[1] >= b[0] - lim) and (a[2] <= b[3] + lim) and (a[3] >= b[2] - lim)


@njit(cache=True, nogil=True)
def _candidate_pairs(p, ex, ey, eb, ego, obj, ob, lims, step_offset, ambiguous, ox0, oy0, bo, bt, bk):
    """The records of candidate p (centres ex, ey (T,), chunk boxes eb) against every object into bo, bt, bk
    (capacity O * T); returns their number (see contact_pairs)."""
    ecos, esin, speed, min_speed, use_mask = ego
    ocen, opres, ocos, osin, ohl, ohw = obj
    T = ex.shape[0]
    nch = eb.shape[0] - 1
    n = 0
    for o in range(ocen.shape[0]):
        lim = lims[o]
        # the numpy path's object-level pruning (whole tracks), then chunk boxes: steps whose pairs are farther
        # apart than lim on some axis are skipped (d2 > lim2 there; pairs within ulps of lim are 1e-6 m outside
        # the bounding circles, so never a contact either way)
        if not _overlap(eb[nch], ob[o, nch], lim):
            continue
        lim2 = lim * lim
        done = False
        for c in range(nch):
            if done:
                break
            if not _overlap(eb[c], ob[o, c], lim):
                continue
            for t in range(c * CHUNK, min(T, (c + 1) * CHUNK)):
                st = t + step_offset
                if not opres[o, st]:
                    continue
                dx = ex[t] - ocen[o, st, 0]
                dy = ey[t] - ocen[o, st, 1]
                if not (dx * dx + dy * dy <= lim2):
                    continue
                if use_mask and not (speed[p, t] >= min_speed):
                    continue
                tx = (ocen[o, st, 0] - ox0) - (ex[t] - ox0)
                ty = (ocen[o, st, 1] - oy0) - (ey[t] - oy0)
                m = _obb_margin(tx, ty, ecos[p, t], esin[p, t], ocos[o, st], osin[o, st], ohl[o], ohw[o])
                if m > ambiguous:
                    bk[n] = HIT
                elif abs(m) <= ambiguous:
                    bk[n] = AMBIGUOUS_PAIR
                else:
                    continue
                bo[n] = o
                bt[n] = t
                n += 1
                if bk[n - 1] == HIT:
                    done = True
                    break
    return n


@njit(cache=True, nogil=True)
def contact_pairs(ego, obj, orad, step_offset, ego_radius, ambiguous):
    """Broad phase + separating-axis test of :func:`.collisions.box_contacts`, one (candidate, object) at a time.

    ego = (coords, dxx, dxy, dt, shifted, ecos, esin, speed, min_speed, use_mask): coords (P, T, 5, 2) ego
    boxes (the centre, index 4, is used), translated by (dxx, dxy) * dt when ``shifted`` (TTC projection);
    ecos, esin (P, T) heading cosines/sines; a pair is eligible when ``speed >= min_speed`` (only when
    ``use_mask``). obj = (ocen (O, S, 2), opres, ocos, osin (O, S), ohl, ohw (O,)) object tracks; orad (O,).
    Returns (p, t, o, kind) in (p, o, t) order: every near pair whose margin is within ``ambiguous`` of zero
    (kind AMBIGUOUS_PAIR, for GEOS) and, per (p, o), the first pair with margin > ambiguous (kind HIT); pairs
    after that first hit are not needed by the first-contact metrics and are not returned. Nothing of size
    P x T is allocated (first-touch page faults of fresh buffers cost more than the loops here)."""
    coords, dxx, dxy, dt, shifted = ego[0], ego[1], ego[2], ego[3], ego[4]
    rest = (ego[5], ego[6], ego[7], ego[8], ego[9])
    ocen, opres = obj[0], obj[1]
    P, T = coords.shape[0], coords.shape[1]
    O = ocen.shape[0]
    ox0, oy0 = _centre(coords, dxx, dxy, dt, shifted, 0, 0)  # the numpy path's origin: the first ego centre
    nch = (T + CHUNK - 1) // CHUNK
    ob = np.empty((O, nch + 1, 4))
    lims = np.empty(O)
    for o in range(O):
        _chunk_boxes(
            ocen[o, step_offset : step_offset + T, 0],
            ocen[o, step_offset : step_offset + T, 1],
            opres[o, step_offset : step_offset + T],
            ob[o],
        )
        lims[o] = ego_radius + orad[o] + 1e-6
    eb = np.empty((nch + 1, 4))
    ex = np.empty(T)
    ey = np.empty(T)
    every = np.ones(T, np.bool_)
    bo = np.empty(O * T, np.int64)
    bt = np.empty(O * T, np.int64)
    bk = np.empty(O * T, np.int8)
    cap = 4096
    rp = np.empty(cap, np.int64)
    rt = np.empty(cap, np.int64)
    ro = np.empty(cap, np.int64)
    rk = np.empty(cap, np.int8)
    n = 0
    for p in range(P):
        for t in range(T):
            ex[t], ey[t] = _centre(coords, dxx, dxy, dt, shifted, p, t)
        _chunk_boxes(ex, ey, every, eb)
        k = _candidate_pairs(p, ex, ey, eb, rest, obj, ob, lims, step_offset, ambiguous, ox0, oy0, bo, bt, bk)
        if k == 0:
            continue
        if n + k > cap:  # grow (outside the hot loops)
            while n + k > cap:
                cap *= 2
            rp, rt, ro, rk = _grow(rp, n, cap), _grow(rt, n, cap), _grow(ro, n, cap), _grow(rk, n, cap)
        rp[n : n + k] = p
        rt[n : n + k] = bt[:k]
        ro[n : n + k] = bo[:k]
        rk[n : n + k] = bk[:k]
        n += k
    return rp[:n].copy(), rt[:n].copy(), ro[:n].copy(), rk[:n].copy()


@njit(inline="always")
def _grow(a, n, cap):
    b = np.empty(cap, a.dtype)
    b[:n] = a[:n]
    return b


@njit(cache=True, nogil=True)
def raster_lookup(x, y, x0, y0, cell, nx, ny, inside, ex_ptr, ex_poly, n_poly):
    """Raster part of :meth:`.polygon_raster.MapRaster.membership`.

    Returns (out, pair_ptr, pair_pts, outside): out (M, W) the INSIDE bits of each point's cell with the bits
    of the cell's EXACT polygons cleared; the points of EXACT (point, polygon) pairs grouped by polygon
    (polygon q's points are pair_pts[pair_ptr[q]:pair_ptr[q + 1]], ascending); the points outside the raster."""
    M = x.shape[0]
    W = inside.shape[1]
    out = np.zeros((M, W), np.uint64)
    lin = np.full(M, -1, np.int64)
    counts = np.zeros(n_poly + 1, np.int64)
    n_out = 0
    for i in range(M):
        ix = np.int64(np.floor((x[i] - x0) / cell))
        iy = np.int64(np.floor((y[i] - y0) / cell))
        if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
            n_out += 1
            continue
        c = ix * ny + iy
        lin[i] = c
        for w in range(W):
            out[i, w] = inside[c, w]
        for e in range(ex_ptr[c], ex_ptr[c + 1]):
            q = ex_poly[e]
            out[i, q // 64] &= ~(np.uint64(1) << np.uint64(q % 64))
            counts[q + 1] += 1
    pair_ptr = np.cumsum(counts)
    fill = pair_ptr[:-1].copy()
    pair_pts = np.empty(pair_ptr[-1], np.int64)
    outside = np.empty(n_out, np.int64)
    k = 0
    for i in range(M):
        c = lin[i]
        if c < 0:
            outside[k] = i
            k += 1
            continue
        for e in range(ex_ptr[c], ex_ptr[c + 1]):
            q = ex_poly[e]
            pair_pts[fill[q]] = i
            fill[q] += 1
    return out, pair_ptr, pair_pts, outside


@njit(inline="always")
def _popcount(v):
    n = 0
    while v:
        v &= v - np.uint64(1)
        n += 1
    return n


@njit(cache=True, nogil=True)
def area_flags(member, drivable, lanes, route):
    """(P, T, 5, W) membership bits, (W,) layer masks -> (multiple_lanes, non_drivable, oncoming), (P, T) bool:
    the bit tests of :func:`.ego_areas.ego_areas`."""
    P, T, _, W = member.shape
    multiple = np.zeros((P, T), np.bool_)
    non_drivable = np.zeros((P, T), np.bool_)
    oncoming = np.zeros((P, T), np.bool_)
    for p in range(P):
        for t in range(T):
            covered = 0
            for k in range(4):
                for w in range(W):
                    if member[p, t, k, w] & drivable[w]:
                        covered += 1
                        break
            non_drivable[p, t] = covered < 4
            n_lanes = 0
            some_all = False
            for w in range(W):
                b0 = member[p, t, 0, w] & lanes[w]
                b1 = member[p, t, 1, w] & lanes[w]
                b2 = member[p, t, 2, w] & lanes[w]
                b3 = member[p, t, 3, w] & lanes[w]
                n_lanes += _popcount(b0 | b1 | b2 | b3)
                if b0 & b1 & b2 & b3:
                    some_all = True
            multiple[p, t] = (n_lanes > 1) and not some_all
            on_route = False
            for w in range(W):
                if member[p, t, 4, w] & route[w]:
                    on_route = True
                    break
            oncoming[p, t] = not on_route
    return multiple, non_drivable, oncoming


@njit(inline="always")
def _dist(ax, ay, bx, by):
    dx = ax - bx
    dy = ay - by
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True, nogil=True)
def locate_points(line: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """``shapely.line_locate_point(LineString(line), points(px, py))`` (GEOS ``LengthIndexOfPoint``): the length
    along the polyline of the point nearest to each query point, the first segment of strictly smallest
    distance winning, with GEOS's segment distance and projection factor formulas.

    A segment whose bounding box is farther than the best distance so far (plus 1e-9 m, far above rounding)
    cannot win and is skipped without changing the answer."""
    K = line.shape[0]
    M = px.shape[0]
    out = np.empty(M)
    nseg = K - 1
    start = np.empty(max(nseg, 0))
    seglen = np.empty(max(nseg, 0))
    acc = 0.0
    for s in range(nseg):
        start[s] = acc
        seglen[s] = _dist(line[s, 0], line[s, 1], line[s + 1, 0], line[s + 1, 1])
        acc += seglen[s]
    for i in range(M):
        x, y = px[i], py[i]
        best = np.inf
        measure = -1.0
        for s in range(nseg):
            ax, ay, bx, by = line[s, 0], line[s, 1], line[s + 1, 0], line[s + 1, 1]
            gx = max(min(ax, bx) - x, 0.0, x - max(ax, bx))
            gy = max(min(ay, by) - y, 0.0, y - max(ay, by))
            if gx > best + 1e-9 or gy > best + 1e-9:
                continue
            # Distance::pointToSegment
            if ax == bx and ay == by:
                d = _dist(x, y, ax, ay)
            else:
                len2 = (bx - ax) * (bx - ax) + (by - ay) * (by - ay)
                r = ((x - ax) * (bx - ax) + (y - ay) * (by - ay)) / len2
                if r <= 0.0:
                    d = _dist(x, y, ax, ay)
                elif r >= 1.0:
                    d = _dist(x, y, bx, by)
                else:
                    sd = ((ay - y) * (bx - ax) - (ax - x) * (by - ay)) / len2
                    d = abs(sd) * math.sqrt(len2)
            if not (d < best):
                continue
            # LineSegment::projectionFactor, LengthIndexOfPoint::segmentNearestMeasure
            if x == ax and y == ay:
                f = 0.0
            elif x == bx and y == by:
                f = 1.0
            else:
                dx = bx - ax
                dy = by - ay
                l2 = dx * dx + dy * dy
                f = ((x - ax) * dx + (y - ay) * dy) / l2 if l2 > 0.0 else np.nan
            if f <= 0.0:
                m = start[s]
            elif f <= 1.0:
                m = start[s] + f * seglen[s]
            else:
                m = start[s] + seglen[s]
            if m > -1.0:
                best = d
                measure = m
        out[i] = measure
    return out


@njit(inline="always")
def _numpy_sum(a, lo, hi):
    """``a[lo:hi].sum()`` as numpy computes it for a contiguous run (pairwise_sum): sequential below 8 terms, else
    8 interleaved accumulators combined as a tree, then the remaining terms in order."""
    n = hi - lo
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r = np.empty(8)
    for j in range(8):
        r[j] = a[lo + j]
    i = 8
    while i < n - (n % 8):
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def oncoming_progress_max(coords, oncoming, horizon):
    """(P,) the largest progress against traffic over any window of ``horizon`` + 1 steps (``pdm_scorer._ddc``):
    centre step lengths where the centre is ONCOMING_TRAFFIC, window sums with numpy's summation order."""
    P, T = oncoming.shape
    out = np.zeros(P)
    prog = np.empty(T)
    for p in range(P):
        some = False
        prog[0] = 0.0
        for t in range(1, T):
            if oncoming[p, t]:
                dx = coords[p, t, 4, 0] - coords[p, t - 1, 4, 0]
                dy = coords[p, t, 4, 1] - coords[p, t - 1, 4, 1]
                prog[t] = math.sqrt(dx * dx + dy * dy)
                some = some or prog[t] != 0.0
            else:
                prog[t] = 0.0
        if some:  # rows without oncoming progress have all window sums 0
            best = -np.inf
            for t in range(T):
                best = max(best, _numpy_sum(prog, max(0, t - horizon), t + 1))
            out[p] = best
    return out
