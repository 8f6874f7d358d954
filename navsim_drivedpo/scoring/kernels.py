"""numba kernels of the scorer (backend ``"numba"``, :mod:`..simulation.backend`): ego box coordinates, the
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

from ..common.vehicle import HALF_LENGTH, HALF_WIDTH, REAR_AXLE_TO_CENTER

HIT, AMBIGUOUS_PAIR = 1, 2  # kinds of the contact records of :func:`contact_pairs`
CHUNK = 8  # steps per bounding box of the broad phase
_HALF_PI = np.pi / 2.0


@njit(cache=True, nogil=True)
def ego_coords(states: np.ndarray) -> np.ndarray:
    """(P, T, 11) states -> (P, T, 5, 2): :func:`.ego_geometry.ego_coords`."""
    P, T = states.shape[0], states.shape[1]
    out = np.empty((P, T, 5, 2))
    lons = (HALF_LENGTH, -HALF_LENGTH, -HALF_LENGTH, HALF_LENGTH)  # FL, RL, RR, FR
    lats = (HALF_WIDTH, HALF_WIDTH, -HALF_WIDTH, -HALF_WIDTH)
    for p in range(P):
        for t in range(T):
            h = states[p, t, 2]
            c, s = math.cos(h), math.sin(h)
            hl = h + _HALF_PI
            cl, sl = math.cos(hl), math.sin(hl)
            cx = states[p, t, 0] + REAR_AXLE_TO_CENTER * c
            cy = states[p, t, 1] + REAR_AXLE_TO_CENTER * s
            out[p, t, 4, 0] = cx
            out[p, t, 4, 1] = cy
            for k in range(4):
                out[p, t, k, 0] = cx + ((lats[k] * cl) + (lons[k] * c))
                out[p, t, k, 1] = cy + ((lats[k] * sl) + (lons[k] * s))
    return out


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


@njit(cache=True, nogil=True)
def _object_pairs(o, ego, obj, eb, lim, step_offset, ambiguous, ox0, oy0, bp, bt, bk):
    """The records of one object into bp, bt, bk (capacity P * T); returns their number (see contact_pairs)."""
    coords, dxx, dxy, dt, shifted, ecos, esin, speed, min_speed, use_mask = ego
    ocen, opres, ocos, osin, ohl, ohw = obj
    P, T = coords.shape[0], coords.shape[1]
    nch = eb.shape[1] - 1
    lim2 = lim * lim
    ob = np.empty((nch + 1, 4))
    for c in range(nch + 1):
        ob[c, 0], ob[c, 1], ob[c, 2], ob[c, 3] = np.inf, -np.inf, np.inf, -np.inf
    for t in range(T):
        st = t + step_offset
        if opres[o, st]:
            for c in (t // CHUNK, nch):
                ob[c, 0] = min(ob[c, 0], ocen[o, st, 0])
                ob[c, 1] = max(ob[c, 1], ocen[o, st, 0])
                ob[c, 2] = min(ob[c, 2], ocen[o, st, 1])
                ob[c, 3] = max(ob[c, 3], ocen[o, st, 1])
    n = 0
    if ob[nch, 0] > ob[nch, 1]:  # never present in the window
        return n
    for p in range(P):
        # the numpy path's object-level pruning (whole tracks), then chunk boxes: steps whose pairs are
        # farther apart than lim on some axis are skipped (d2 > lim2 there; pairs within ulps of lim are
        # 1e-6 m outside the bounding circles, so never a contact either way)
        if not (
            (eb[p, nch, 0] <= ob[nch, 1] + lim)
            and (eb[p, nch, 1] >= ob[nch, 0] - lim)
            and (eb[p, nch, 2] <= ob[nch, 3] + lim)
            and (eb[p, nch, 3] >= ob[nch, 2] - lim)
        ):
            continue
        done = False
        for c in range(nch):
            if done:
                break
            if not (
                (eb[p, c, 0] <= ob[c, 1] + lim)
                and (eb[p, c, 1] >= ob[c, 0] - lim)
                and (eb[p, c, 2] <= ob[c, 3] + lim)
                and (eb[p, c, 3] >= ob[c, 2] - lim)
            ):
                continue
            for t in range(c * CHUNK, min(T, (c + 1) * CHUNK)):
                st = t + step_offset
                if not opres[o, st]:
                    continue
                ex, ey = _centre(coords, dxx, dxy, dt, shifted, p, t)
                dx = ex - ocen[o, st, 0]
                dy = ey - ocen[o, st, 1]
                if not (dx * dx + dy * dy <= lim2):
                    continue
                if use_mask and not (speed[p, t] >= min_speed):
                    continue
                tx = (ocen[o, st, 0] - ox0) - (ex - ox0)
                ty = (ocen[o, st, 1] - oy0) - (ey - oy0)
                m = _obb_margin(tx, ty, ecos[p, t], esin[p, t], ocos[o, st], osin[o, st], ohl[o], ohw[o])
                if m > ambiguous:
                    bk[n] = HIT
                elif abs(m) <= ambiguous:
                    bk[n] = AMBIGUOUS_PAIR
                else:
                    continue
                bp[n] = p
                bt[n] = t
                n += 1
                if bk[n - 1] == HIT:
                    done = True
                    break
    return n


@njit(cache=True, nogil=True)
def contact_pairs(ego, obj, orad, step_offset, ego_radius, ambiguous):
    """Broad phase + separating-axis test of :func:`.collisions.box_contacts`, one (object, candidate) at a time.

    ego = (coords, dxx, dxy, dt, shifted, ecos, esin, speed, min_speed, use_mask): coords (P, T, 5, 2) ego
    boxes (the centre, index 4, is used), translated by (dxx, dxy) * dt when ``shifted`` (TTC projection);
    ecos, esin (P, T) heading cosines/sines; a pair is eligible when ``speed >= min_speed`` (only when
    ``use_mask``). obj = (ocen (O, S, 2), opres, ocos, osin (O, S), ohl, ohw (O,)) object tracks; orad (O,).
    Returns (p, t, o, kind) in (o, p, t) order: every near pair whose margin is within ``ambiguous`` of zero
    (kind AMBIGUOUS_PAIR, for GEOS) and, per (o, p), the first pair with margin > ambiguous (kind HIT); pairs
    after that first hit are not needed by the first-contact metrics and are not returned."""
    coords, dxx, dxy, dt, shifted = ego[0], ego[1], ego[2], ego[3], ego[4]
    P, T = coords.shape[0], coords.shape[1]
    O = obj[0].shape[0]
    ox0, oy0 = _centre(coords, dxx, dxy, dt, shifted, 0, 0)  # the numpy path's origin: the first ego centre
    nch = (T + CHUNK - 1) // CHUNK
    # bounding boxes of each candidate's centre track, per chunk of CHUNK steps and whole (index nch)
    eb = np.empty((P, nch + 1, 4))
    for p in range(P):
        for c in range(nch + 1):
            eb[p, c, 0], eb[p, c, 1], eb[p, c, 2], eb[p, c, 3] = np.inf, -np.inf, np.inf, -np.inf
        for t in range(T):
            ex, ey = _centre(coords, dxx, dxy, dt, shifted, p, t)
            for c in (t // CHUNK, nch):
                eb[p, c, 0] = min(eb[p, c, 0], ex)
                eb[p, c, 1] = max(eb[p, c, 1], ex)
                eb[p, c, 2] = min(eb[p, c, 2], ey)
                eb[p, c, 3] = max(eb[p, c, 3], ey)
    # one object's records at most P * T (one per step); the hot loops write into fixed buffers
    bp = np.empty(P * T, np.int64)
    bt = np.empty(P * T, np.int64)
    bk = np.empty(P * T, np.int8)
    counts = np.zeros(O, np.int64)
    chunks = []
    for o in range(O):
        lim = ego_radius + orad[o] + 1e-6
        k = _object_pairs(o, ego, obj, eb, lim, step_offset, ambiguous, ox0, oy0, bp, bt, bk)
        counts[o] = k
        chunks.append((bp[:k].copy(), bt[:k].copy(), bk[:k].copy()))
    n = counts.sum()
    rp = np.empty(n, np.int64)
    rt = np.empty(n, np.int64)
    ro = np.empty(n, np.int64)
    rk = np.empty(n, np.int8)
    i = 0
    for o in range(O):
        k = counts[o]
        cp, ct, ck = chunks[o]
        rp[i : i + k] = cp
        rt[i : i + k] = ct
        ro[i : i + k] = o
        rk[i : i + k] = ck
        i += k
    return rp, rt, ro, rk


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
