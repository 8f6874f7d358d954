"""numba kernels of the scorer (backend ``"numba"``, :mod:`..simulation.backend`): the NC / TTC broad phase
with its separating-axis test (all step offsets in one pass), GEOS's prepared point-in-polygon (map raster
fill, raster look-up with the exact cells, ego-area bits), progress along the centreline, DDC window sums and
comfort's rounding / unwrap / bounds.

Each kernel repeats the numpy path's arithmetic in the same order (no fast-math), so it returns the same
numbers. Where the numpy path calls GEOS for point-in-polygon, :func:`_contains` repeats GEOS's own arithmetic
(envelope, RayCrossingCounter, CGAlgorithmsDD's filtered double-double orientation); SAT margins within 1e-7 m
of touching are returned to the caller, which decides them with shapely exactly as the numpy path does.
Compiled on first use and cached on disk (``cache=True``).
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


@njit(cache=True, nogil=True, boundscheck=False)
def contact_pairs(states, coords, ecos, esin, obj, orad, offsets, shifted, use_mask, min_speed, ego_radius, ambiguous):
    """Broad phase + separating-axis test of :func:`.collisions.box_contacts`, one (candidate, object) at a time,
    for every step offset s of ``offsets`` (NC: [0]; TTC: [0, 3, 6, 9]) in one pass over the candidates.

    states (P, T, 11) (speeds hypot(vx, vy)), coords (P, T, 5, 2) ego boxes (the centre, index 4, is used),
    translated by (cos h * speed) * (s * 0.1) where ``shifted[i]`` for offset i (TTC projection, as the numpy
    path's ``coords[:, :, 4] + dxy * dt``); ecos, esin (P, T) heading cosines/sines; a pair is eligible when
    ``speed >= min_speed`` (only where ``use_mask[i]``); NC and TTC run in one pass as offsets [0, 0, 3, 6, 9]
    with flags [F, T, T, T, T]. obj = (ocen (O, S, 2), opres, ocos, osin (O, S), ohl,
    ohw (O,)) object tracks, compared at step t + s; orad (O,). Returns (p, t, o, kind, offset index) in
    (p, offset, o, t) order: every near pair whose margin is within ``ambiguous`` of zero (kind
    AMBIGUOUS_PAIR, for GEOS) and, per (p, offset, o), the first pair with margin > ambiguous (kind HIT);
    pairs after that first hit are not needed by the first-contact metrics and are not returned. Nothing of
    size P x T is allocated (first-touch page faults of fresh buffers cost more than the loops here)."""
    ocen, opres, ocos, osin, ohl, ohw = obj
    P, T = coords.shape[0], coords.shape[1]
    O = ocen.shape[0]
    S = offsets.shape[0]
    nch = (T + CHUNK - 1) // CHUNK
    ob = np.empty((S, O, nch + 1, 4))
    lims = np.empty(O)
    origin = np.empty((S, 2))
    dts = np.empty(S)
    every = np.ones(T, np.bool_)
    any_shift = False
    any_speed = False
    for si in range(S):
        any_shift = any_shift or shifted[si]
        any_speed = any_speed or shifted[si] or use_mask[si]
    for si in range(S):
        so = offsets[si]
        dts[si] = float(so) * 0.1
        for o in range(O):
            _chunk_boxes(ocen[o, so : so + T, 0], ocen[o, so : so + T, 1], opres[o, so : so + T], ob[si, o])
    for o in range(O):
        lims[o] = ego_radius + orad[o] + 1e-6
    speed0 = math.hypot(states[0, 0, 3], states[0, 0, 4]) if P else 0.0
    for si in range(S):  # the numpy path's origin: the first (shifted) ego centre
        if shifted[si]:
            origin[si, 0] = coords[0, 0, 4, 0] + (ecos[0, 0] * speed0) * dts[si]
            origin[si, 1] = coords[0, 0, 4, 1] + (esin[0, 0] * speed0) * dts[si]
        else:
            origin[si, 0], origin[si, 1] = coords[0, 0, 4, 0], coords[0, 0, 4, 1]
    eb = np.empty((nch + 1, 4))
    ex = np.empty(T)
    ey = np.empty(T)
    ux = np.empty(T)
    uy = np.empty(T)
    speed = np.zeros(T)
    smax = np.zeros(nch + 1)
    pad = np.zeros(nch + 1)
    have = np.zeros(nch + 1, np.bool_)
    bo = np.empty(O * T, np.int64)
    bt = np.empty(O * T, np.int64)
    bk = np.empty(O * T, np.int8)
    cap = 4096
    rp = np.empty(cap, np.int64)
    rt = np.empty(cap, np.int64)
    ro = np.empty(cap, np.int64)
    rk = np.empty(cap, np.int8)
    rs = np.empty(cap, np.int64)
    n = 0
    for p in range(P):
        if any_speed:
            for t in range(T):
                vx, vy = states[p, t, 3], states[p, t, 4]
                speed[t] = abs(vx) if vy == 0.0 else math.hypot(vx, vy)  # hypot(x, +-0) = |x| exactly
        # unshifted centres and their chunk boxes once per candidate; per chunk the largest speed, which bounds
        # the TTC projection |(cos h * speed) * dt| <= speed * dt: the chunk boxes padded by it (and 1e-6 m for
        # the rounding of the shifted sums) contain the shifted centres, so pruning with them is conservative,
        # and a chunk's shifted centres are computed only where an object is near
        for t in range(T):
            ux[t], uy[t] = coords[p, t, 4, 0], coords[p, t, 4, 1]
        _chunk_boxes(ux, uy, every, eb)
        if any_shift:
            whole = 0.0
            for c in range(nch):
                m = 0.0
                for t in range(c * CHUNK, min(T, (c + 1) * CHUNK)):
                    m = max(m, speed[t])
                smax[c] = m
                whole = max(whole, m)
            smax[nch] = whole
        for si in range(S):
            dt = dts[si]
            sh = shifted[si]
            msk = use_mask[si]
            for c in range(nch + 1):
                pad[c] = (smax[c] * dt * (1.0 + 1e-12) + 1e-6) if sh else 0.0
                have[c] = not sh
            if not sh:
                for t in range(T):
                    ex[t], ey[t] = ux[t], uy[t]
            ox0, oy0 = origin[si, 0], origin[si, 1]
            step_offset = offsets[si]
            # the candidate's records against every object (inline: a call per candidate costs reference
            # counting on every array argument)
            k = 0
            for o in range(O):
                lim = lims[o]
                # the numpy path's object-level pruning (whole tracks), then chunk boxes: steps whose pairs are
                # farther apart than lim on some axis are skipped (d2 > lim2 there; pairs within ulps of lim are
                # 1e-6 m outside the bounding circles, so never a contact either way)
                lp = lim + pad[nch]
                if not (
                    (eb[nch, 0] <= ob[si, o, nch, 1] + lp)
                    and (eb[nch, 1] >= ob[si, o, nch, 0] - lp)
                    and (eb[nch, 2] <= ob[si, o, nch, 3] + lp)
                    and (eb[nch, 3] >= ob[si, o, nch, 2] - lp)
                ):
                    continue
                lim2 = lim * lim
                done = False
                for c in range(nch):
                    if done:
                        break
                    lp = lim + pad[c]
                    if not (
                        (eb[c, 0] <= ob[si, o, c, 1] + lp)
                        and (eb[c, 1] >= ob[si, o, c, 0] - lp)
                        and (eb[c, 2] <= ob[si, o, c, 3] + lp)
                        and (eb[c, 3] >= ob[si, o, c, 2] - lp)
                    ):
                        continue
                    if not have[c]:  # the numpy path's coords[:, :, 4] + dxy * dt for this chunk
                        for t in range(c * CHUNK, min(T, (c + 1) * CHUNK)):
                            ex[t] = ux[t] + (ecos[p, t] * speed[t]) * dt
                            ey[t] = uy[t] + (esin[p, t] * speed[t]) * dt
                        have[c] = True
                    for t in range(c * CHUNK, min(T, (c + 1) * CHUNK)):
                        st = t + step_offset
                        if not opres[o, st]:
                            continue
                        dx = ex[t] - ocen[o, st, 0]
                        dy = ey[t] - ocen[o, st, 1]
                        if not (dx * dx + dy * dy <= lim2):
                            continue
                        if msk and not (speed[t] >= min_speed):
                            continue
                        tx = (ocen[o, st, 0] - ox0) - (ex[t] - ox0)
                        ty = (ocen[o, st, 1] - oy0) - (ey[t] - oy0)
                        m = _obb_margin(tx, ty, ecos[p, t], esin[p, t], ocos[o, st], osin[o, st], ohl[o], ohw[o])
                        if m > ambiguous:
                            bk[k] = HIT
                        elif abs(m) <= ambiguous:
                            bk[k] = AMBIGUOUS_PAIR
                        else:
                            continue
                        bo[k] = o
                        bt[k] = t
                        k += 1
                        if bk[k - 1] == HIT:
                            done = True
                            break
            if k == 0:
                continue
            if n + k > cap:  # grow (outside the hot loops)
                while n + k > cap:
                    cap *= 2
                rp, rt, ro = _grow(rp, n, cap), _grow(rt, n, cap), _grow(ro, n, cap)
                rk, rs = _grow(rk, n, cap), _grow(rs, n, cap)
            rp[n : n + k] = p
            rt[n : n + k] = bt[:k]
            ro[n : n + k] = bo[:k]
            rk[n : n + k] = bk[:k]
            rs[n : n + k] = si
            n += k
    return rp[:n].copy(), rt[:n].copy(), ro[:n].copy(), rk[:n].copy(), rs[:n].copy()


@njit(inline="always")
def _grow(a, n, cap):
    b = np.empty(cap, a.dtype)
    b[:n] = a[:n]
    return b


# --- GEOS's point-in-polygon (shapely.contains_xy on a prepared polygon), operation for operation: the envelope
# test, then the ray-crossing count of RayCrossingCounter::countSegment over every ring segment with
# CGAlgorithmsDD::orientationIndex (a floating-point filter, else GEOS's double-double arithmetic, math/DD.cpp);
# contains = INTERIOR (an odd count and the point on no segment). GEOS's rectangle shortcut (RectangleContains:
# strictly inside the envelope) gives the same answer as the ray count on an axis-aligned rectangle.
_DD_SPLIT = 134217729.0  # 2^27 + 1, DD::SPLIT


@njit(inline="always")
def _dd_add(hi, lo, yhi, ylo):
    """DD::selfAdd(yhi, ylo) of (hi, lo)."""
    S = hi + yhi
    T = lo + ylo
    e = S - hi
    f = T - lo
    s = S - e
    t = T - f
    s = (yhi - e) + (hi - s)
    t = (ylo - f) + (lo - t)
    e = s + T
    H = S + e
    h = e + (S - H)
    e = t + h
    zhi = H + e
    zlo = e + (H - zhi)
    return zhi, zlo


@njit(inline="always")
def _dd_mul(hi, lo, yhi, ylo):
    """DD::selfMultiply(yhi, ylo) of (hi, lo)."""
    C = _DD_SPLIT * hi
    hx = C - hi
    c = _DD_SPLIT * yhi
    hx = C - hx
    tx = hi - hx
    hy = c - yhi
    C = hi * yhi
    hy = c - hy
    ty = yhi - hy
    c = ((((hx * hy - C) + hx * ty) + tx * hy) + tx * ty) + (hi * ylo + lo * yhi)
    zhi = C + c
    hx = C - zhi
    zlo = c + hx
    return zhi, zlo


@njit(inline="always")
def _orientation_index(p1x, p1y, p2x, p2y, qx, qy):
    """CGAlgorithmsDD::orientationIndex: 1 left, -1 right, 0 collinear."""
    detleft = (p1x - qx) * (p2y - qy)
    detright = (p1y - qy) * (p2x - qx)
    det = detleft - detright
    error = abs(detleft + detright) * 3.3306690621773724e-16
    if abs(det) >= error:
        return (1 if det > 0 else 0) - (1 if det < 0 else 0)
    dx1h, dx1l = _dd_add(p2x, 0.0, -p1x, 0.0)
    dy1h, dy1l = _dd_add(p2y, 0.0, -p1y, 0.0)
    dx2h, dx2l = _dd_add(qx, 0.0, -p2x, 0.0)
    dy2h, dy2l = _dd_add(qy, 0.0, -p2y, 0.0)
    mh, ml = _dd_mul(dx1h, dx1l, dy2h, dy2l)
    nh, nl = _dd_mul(dy1h, dy1l, dx2h, dx2l)
    dh, dl = _dd_add(mh, ml, -1 * nh, -1 * nl)
    if (dh < 0.0) or (dh == 0.0 and dl < 0.0):
        return -1
    if (dh > 0.0) or (dh == 0.0 and dl > 0.0):
        return 1
    return 0


@njit(inline="always")
def _contains(x, y, q, bounds, band, band_ptr, band_seg, vx, vy):
    """shapely.contains_xy(polygons[q], x, y) (prepared). bounds (n, 4) xmin, ymin, xmax, ymax; band (n, 3)
    the polygon's y-band index (first band, number of bands, band height); band q0 + b lists (band_ptr,
    band_seg) the segments (vx, vy[i - 1] -> vx, vy[i], every ring) whose y-range meets band b. Segments
    outside the point's band cannot span its y, and GEOS's count is order-free, so this is RayCrossingCounter
    over every segment as IndexedPointInAreaLocator runs it: INTERIOR = odd count and on no segment."""
    if x < bounds[q, 0] or x > bounds[q, 2] or y < bounds[q, 1] or y > bounds[q, 3]:
        return False  # outside the envelope (PreparedPolygon::envelopeCovers)
    q0, nb, h = np.int64(band[q, 0]), np.int64(band[q, 1]), band[q, 2]
    b = min(max(np.int64(np.floor((y - bounds[q, 1]) / h)), 0), nb - 1)
    crossings = 0
    boundary = False
    for e in range(band_ptr[q0 + b], band_ptr[q0 + b + 1]):
        i = band_seg[e]
        p1x, p1y, p2x, p2y = vx[i - 1], vy[i - 1], vx[i], vy[i]
        if p1x < x and p2x < x:
            continue
        if x == p2x and y == p2y:
            boundary = True  # on a vertex
            break
        if p1y == y and p2y == y:
            if x >= min(p1x, p2x) and x <= max(p1x, p2x):
                boundary = True  # on a horizontal segment
                break
            continue
        if (p1y > y and p2y <= y) or (p2y > y and p1y <= y):
            sign = _orientation_index(p1x, p1y, p2x, p2y, x, y)
            if sign == 0:
                boundary = True  # on the segment
                break
            if p2y < p1y:
                sign = -sign
            if sign > 0:
                crossings += 1
    return (not boundary) and crossings % 2 == 1


@njit(cache=True, nogil=True, boundscheck=False)
def contains_points(q, x, y, geom):
    """(M,) bool: :func:`_contains` of polygon q for every point (shapely.contains_xy(polygons[q], x, y))."""
    bounds, band, band_ptr, band_seg, vx, vy = geom
    out = np.empty(x.shape[0], np.bool_)
    for i in range(x.shape[0]):
        out[i] = _contains(x[i], y[i], q, bounds, band, band_ptr, band_seg, vx, vy)
    return out


@njit(cache=True, nogil=True, boundscheck=False)
def raster_fill(inside, bi, pi, interior, gx, gy, fx, fy, coarse, ncy, geom):
    """Step 2 of :class:`.polygon_raster.MapRaster` (INSIDE bits) for the (coarse cell bi, polygon pi) pairs
    that intersect: the whole coarse block where the polygon contains it properly, else the fine cells whose
    centre (gx[b] + fx, gy[b] + fy, the numpy path's values) the polygon contains (:func:`_contains`)."""
    bounds, band, band_ptr, band_seg, vx, vy = geom
    for n in range(bi.shape[0]):
        b, q = bi[n], pi[n]
        w = q // 64
        val = np.uint64(1) << np.uint64(q % 64)
        i0, j0 = (b // ncy) * coarse, (b % ncy) * coarse
        if interior[n]:
            for i in range(coarse):
                for j in range(coarse):
                    inside[i0 + i, j0 + j, w] |= val
            continue
        for f in range(fx.shape[0]):
            if _contains(gx[b] + fx[f], gy[b] + fy[f], q, bounds, band, band_ptr, band_seg, vx, vy):
                inside[i0 + f // coarse, j0 + f % coarse, w] |= val


@njit(cache=True, nogil=True, boundscheck=False)
def membership_exact(xy, grid, inside, ex_ptr, ex_poly, geom):
    """(M, 2) points -> (M, W) membership bits of :meth:`.polygon_raster.MapRaster.membership`: the raster
    cell's INSIDE bits, the cell's EXACT polygons decided by :func:`_contains` (GEOS's answer); a point outside
    the raster is tested against every polygon. (One flat loop: helpers that take the arrays, inlined or not,
    made it several times slower.)"""
    x0, y0, cell, nx, ny = grid
    bounds, band, band_ptr, band_seg, vx, vy = geom
    M = xy.shape[0]
    W = inside.shape[1]
    n_poly = bounds.shape[0]
    out = np.empty((M, W), np.uint64)
    inv = 1.0 / cell
    pow2 = math.frexp(cell)[0] == 0.5  # then / cell is * (1 / cell) exactly (the default 0.25 m)
    for i in range(M):
        x, y = xy[i, 0], xy[i, 1]
        if pow2:
            ix = np.int64(np.floor((x - x0) * inv))
            iy = np.int64(np.floor((y - y0) * inv))
        else:
            ix = np.int64(np.floor((x - x0) / cell))
            iy = np.int64(np.floor((y - y0) / cell))
        if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
            for w in range(W):
                out[i, w] = 0
            for q in range(n_poly):
                if _contains(x, y, q, bounds, band, band_ptr, band_seg, vx, vy):
                    out[i, q // 64] |= np.uint64(1) << np.uint64(q % 64)
            continue
        c = ix * ny + iy
        for w in range(W):
            out[i, w] = inside[c, w]
        for e in range(ex_ptr[c], ex_ptr[c + 1]):
            q = ex_poly[e]
            bit = np.uint64(1) << np.uint64(q % 64)
            if _contains(x, y, q, bounds, band, band_ptr, band_seg, vx, vy):
                out[i, q // 64] |= bit
            else:
                out[i, q // 64] &= ~bit
    return out


@njit(cache=True, nogil=True, boundscheck=False)
def area_flags_exact(coords, grid, inside, ex_ptr, ex_poly, geom, drivable, lanes, route):
    """(P, T, 5, 2) box coordinates -> (multiple_lanes, non_drivable, oncoming), (P, T) bool: the membership of
    :func:`membership_exact` and the bit tests of :func:`area_flags`, 64 candidates at a time (their
    membership bits stay in cache)."""
    P, T = coords.shape[0], coords.shape[1]
    W = inside.shape[1]
    multiple = np.empty((P, T), np.bool_)
    non_drivable = np.empty((P, T), np.bool_)
    oncoming = np.empty((P, T), np.bool_)
    step = 64
    for lo in range(0, P, step):
        hi = min(P, lo + step)
        pts = coords[lo:hi].reshape(((hi - lo) * T * 5, 2))
        member = membership_exact(pts, grid, inside, ex_ptr, ex_poly, geom)
        m, n, o = area_flags(member.reshape((hi - lo, T, 5, W)), drivable, lanes, route)
        multiple[lo:hi] = m
        non_drivable[lo:hi] = n
        oncoming[lo:hi] = o
    return multiple, non_drivable, oncoming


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


# --- comfort (:func:`.comfort.comfort`): the filter products stay numpy's matmul (BLAS, the same calls as the
# numpy path); the compiled parts are numpy's round(x, 8) (x * 1e8, rint, / 1e8), the heading unwrap and the
# strict bounds, without the temporaries.
@njit(inline="always")
def _round8(v):
    return np.rint(v * 1e8) / 1e8


@njit(cache=True, nogil=True, boundscheck=False)
def round8_(a):
    """In place: a = np.round(a, 8) for a 2-D array."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            a[i, j] = _round8(a[i, j])
    return a


@njit(cache=True, nogil=True, boundscheck=False)
def phase_unwrap(states):
    """:func:`.comfort.phase_unwrap` of the headings states[..., 2]: adj = cumsum(rint(diff(h) / 2 pi)),
    h - 2 pi adj (the cumulative sum accumulated in order, as numpy's)."""
    P, T = states.shape[0], states.shape[1]
    two_pi = 2.0 * np.pi
    out = np.empty((P, T))
    for p in range(P):
        adj = 0.0
        out[p, 0] = states[p, 0, 2] - two_pi * 0.0
        for t in range(1, T):
            r = np.rint((states[p, t, 2] - states[p, t - 1, 2]) / two_pi)
            adj = adj + r if t > 1 else r
            out[p, t] = states[p, t, 2] - two_pi * adj
    return out


@njit(inline="always")
def _rounded_within(a, p, lo, hi):
    """lo < round(a[p, j], 8) < hi for every j. round(v, 8) is within 0.5e-8 + |v| 2^-52 of v (< 1e-8 below
    |v| = 1e6), so a value farther than 1e-8 from both bounds (and below 1e6) is decided without rounding."""
    for j in range(a.shape[1]):
        v = a[p, j]
        if abs(v) < 1e6 and abs(v - lo) > 1e-8 and abs(v - hi) > 1e-8:
            ok = v > lo and v < hi
        else:
            r = _round8(v)
            ok = r > lo and r < hi
        if not ok:
            return False
    return True


@njit(cache=True, nogil=True, boundscheck=False)
def comfort_bounds(lon, lat, mag_jerk, lon_jerk, yaw_acc, yaw_rate, bounds, has_lat):
    """(P,) 1.0 where all six rounded filtered series lie strictly inside their bounds (lon lo, lon hi, lat,
    jerk, lon jerk, yaw acc, yaw rate), else 0.0; ``lat`` is only read when ``has_lat`` (a zero lateral
    acceleration filters to zeros, inside its bounds)."""
    P = lon.shape[0]
    out = np.zeros(P)
    for p in range(P):
        if not _rounded_within(lon, p, bounds[0], bounds[1]):
            continue
        if has_lat and not _rounded_within(lat, p, -bounds[2], bounds[2]):
            continue
        if not _rounded_within(mag_jerk, p, -bounds[3], bounds[3]):
            continue
        if not _rounded_within(lon_jerk, p, -bounds[4], bounds[4]):
            continue
        if not _rounded_within(yaw_acc, p, -bounds[5], bounds[5]):
            continue
        if not _rounded_within(yaw_rate, p, -bounds[6], bounds[6]):
            continue
        out[p] = 1.0
    return out
