"""Exact strict point-in-polygon for many points and polygons, accelerated by a raster (broad phase).

Cells the boundary may touch (every cell within one cell of a boundary sample spaced at most cell/2 apart)
are marked "exact" for that polygon; every other cell lies wholly inside or wholly outside it and takes the
class of its centre. Points in exact cells are tested with ``shapely.contains_xy`` (strict interior, as
NAVSIM), so results are exactly shapely's; the raster only decides the points far from any boundary.
"""

from __future__ import annotations

import numpy as np
import shapely

from ..simulation.backend import Stage


class MapRaster:
    """Membership of many points in many polygons (strict interior), as bitmasks, exactly as shapely.

    A fine grid (``cell`` m) over ``region`` stores per cell an INSIDE bitmask over the polygons (the cell
    lies wholly inside the polygon) and a sparse list of the polygons whose boundary touches the cell
    (EXACT). Boundary cells are found by sampling every edge at <= cell/2 spacing: consecutive samples lie
    in the same, an edge-adjacent (convex union) or a diagonal cell (then the whole 2x2 block is marked),
    and samples within 1e-6 m of a cell edge also mark the neighbour, so every cell the boundary touches is
    marked despite rounding. A cell that no boundary touches is wholly inside or outside, decided by its
    centre. Queries answer INSIDE cells from the bitmask and resolve EXACT (point, polygon) pairs with
    ``shapely.contains_xy``; points outside the region are tested directly. Built coarse-to-fine. With
    ``backend="numba"`` the same steps run compiled, GEOS's point-in-polygon included
    (:func:`.kernels._contains`), with the same bits.
    """

    EPS = 1e-6

    def __init__(self, polygons: np.ndarray, region, cell: float = 0.25, coarse: int = 16, backend: str = "numpy"):
        """``backend`` "numba": the fine-cell classification of step 2 runs compiled (GEOS's point-in-polygon,
        :func:`.kernels.raster_fill`), the same bits."""
        self.polygons = polygons
        self.P = len(polygons)
        self.W = max(1, (self.P + 63) // 64)
        self.cell = cell
        xmin, ymin, xmax, ymax = region
        self.x0, self.y0 = xmin, ymin
        G = cell * coarse
        ncx, ncy = max(1, int(np.ceil((xmax - xmin) / G))), max(1, int(np.ceil((ymax - ymin) / G)))
        self.nx, self.ny = ncx * coarse, ncy * coarse
        self.inside = np.zeros((self.nx * self.ny, self.W), dtype=np.uint64)
        self.ex_ptr = np.zeros(self.nx * self.ny + 1, dtype=np.int64)
        self.ex_poly = np.zeros(0, dtype=np.int64)
        if self.P == 0:
            return
        shapely.prepare(polygons)
        # 1. boundary cells per polygon
        ex_cells, ex_polys = [], []
        for p in range(self.P):
            cells = self._boundary_cells(polygons[p])
            ex_cells.append(cells)
            ex_polys.append(np.full(len(cells), p, dtype=np.int64))
        cells = np.concatenate(ex_cells)
        polys = np.concatenate(ex_polys)
        order = np.lexsort((polys, cells))
        cells, polys = cells[order], polys[order]
        # CSR row pointers: ex_ptr[c] = number of (cell, polygon) entries with cell < c (cells are sorted)
        self.ex_ptr = np.zeros(self.nx * self.ny + 1, dtype=np.int64)
        np.cumsum(np.bincount(cells, minlength=self.nx * self.ny), out=self.ex_ptr[1:])
        self.ex_poly = polys
        # 2. inside bits: coarse cells wholly inside fill at once; the others classify fine cell centres
        cx0 = xmin + np.arange(ncx) * G
        cy0 = ymin + np.arange(ncy) * G
        gx, gy = np.meshgrid(cx0, cy0, indexing="ij")
        gx, gy = gx.ravel(), gy.ravel()
        boxes = shapely.box(gx, gy, gx + G, gy + G)
        tree = shapely.STRtree(polygons)
        bi, pi = tree.query(boxes, predicate="intersects")
        interior = shapely.contains_properly(polygons[pi], boxes[bi])
        fine = (np.arange(coarse) + 0.5) * cell
        fx, fy = np.meshgrid(fine, fine, indexing="ij")
        fx, fy = fx.ravel(), fy.ravel()
        fi, fj = np.meshgrid(np.arange(coarse), np.arange(coarse), indexing="ij")
        fi, fj = fi.ravel(), fj.ravel()
        inside = self.inside.reshape(self.nx, self.ny, self.W)
        RASTER(backend).fill(self, inside, bi, pi, interior, (gx, gy), (fx, fy), (fi, fj), coarse, ncy)

    def _boundary_cells(self, polygon) -> np.ndarray:
        cell = self.cell
        rings = [shapely.get_coordinates(shapely.get_exterior_ring(polygon))]
        rings += [
            shapely.get_coordinates(shapely.get_interior_ring(polygon, k))
            for k in range(shapely.get_num_interior_rings(polygon))
        ]
        out = []
        for ring in rings:
            a, b = ring[:-1], ring[1:]
            n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / (cell / 2.0)).astype(int))
            rep = np.repeat(np.arange(len(a)), n + 1)
            # np.linspace(0, 1, k + 1) of every edge at once, with linspace's arithmetic (j * (1 / k) + 0, last = 1)
            first = np.cumsum(n + 1) - (n + 1)
            frac = (np.arange(len(rep)) - np.repeat(first, n + 1)) * np.repeat(1.0 / n, n + 1) + 0.0
            frac[first + n] = 1.0
            pts = a[rep] + (b[rep] - a[rep]) * frac[:, None]
            u = (pts[:, 0] - self.x0) / cell
            v = (pts[:, 1] - self.y0) / cell
            ix, iy = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
            fu, fv = u - ix, v - iy
            e = self.EPS / cell
            cand = [(ix, iy)]
            for dx, mx in ((-1, fu < e), (1, fu > 1 - e)):
                cand.append((ix[mx] + dx, iy[mx]))
            for dy, my in ((-1, fv < e), (1, fv > 1 - e)):
                cand.append((ix[my], iy[my] + dy))
            both = [((fu < e), -1), ((fu > 1 - e), 1)]
            for mx, dx in both:
                for my, dy in (((fv < e), -1), ((fv > 1 - e), 1)):
                    m = mx & my
                    cand.append((ix[m] + dx, iy[m] + dy))
            # consecutive samples in diagonal cells: mark the 2x2 block
            d = (np.abs(np.diff(ix)) == 1) & (np.abs(np.diff(iy)) == 1)
            k = np.flatnonzero(d)
            cand.append((ix[k], iy[k + 1]))
            cand.append((ix[k + 1], iy[k]))
            cx = np.concatenate([c[0] for c in cand])
            cy = np.concatenate([c[1] for c in cand])
            ok = (cx >= 0) & (cx < self.nx) & (cy >= 0) & (cy < self.ny)
            out.append(cx[ok] * self.ny + cy[ok])
        return np.unique(np.concatenate(out))

    def membership(self, x: np.ndarray, y: np.ndarray, backend: str = "numpy") -> np.ndarray:
        """(M,) points -> (M, W) uint64 bitmasks: bit p of word p // 64 set iff polygon p strictly contains the
        point. ``backend`` "numba": all in compiled code (:func:`.kernels.membership_exact`)."""
        if self.P == 0 or len(x) == 0:
            return np.zeros((len(x), self.W), dtype=np.uint64)
        return RASTER(backend).membership(self, x, y)

    def compiled_inputs(self):
        """The raster and the polygons as the compiled kernels take them (:mod:`.kernels`): grid
        (x0, y0, cell, nx, ny), INSIDE bits, EXACT lists and geom (:func:`polygon_segment_bands`), built once."""
        got = getattr(self, "_compiled", None)
        if got is None:
            grid = (float(self.x0), float(self.y0), float(self.cell), int(self.nx), int(self.ny))
            geom = getattr(self, "_geom", None)
            geom = polygon_segment_bands(self.polygons) if geom is None else geom
            got = self._compiled = (grid, self.inside, self.ex_ptr, self.ex_poly, geom)
        return got


class _NumpyRaster:
    """The raster's fill and look-up in numpy, with ``shapely.contains_xy`` for the exact cells (the reference)."""

    @staticmethod
    def fill(raster: MapRaster, inside, bi, pi, interior, coarse_xy, fine_xy, fine_ij, coarse: int, ncy: int) -> None:
        """Set the INSIDE bits ``inside`` (nx, ny, W) of the (coarse box ``bi``, polygon ``pi``) pairs: whole
        coarse cells where ``interior``, else the fine cells whose centre the polygon strictly contains."""
        gx, gy = coarse_xy
        fx, fy = fine_xy
        fi, fj = fine_ij
        for b, p, full in zip(bi, pi, interior):
            w, bit = divmod(int(p), 64)
            val = np.uint64(1) << np.uint64(bit)
            i0, j0 = (b // ncy) * coarse, (b % ncy) * coarse
            if full:
                inside[i0 : i0 + coarse, j0 : j0 + coarse, w] |= val
            else:
                ok = shapely.contains_xy(raster.polygons[p], gx[b] + fx, gy[b] + fy)
                inside[i0 + fi[ok], j0 + fj[ok], w] |= val

    @staticmethod
    def membership(raster: MapRaster, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`MapRaster.membership` of M >= 1 points, for a raster with polygons."""
        M = len(x)
        if getattr(raster, "_ex_cnt", None) is None:
            raster._ex_cnt = np.diff(raster.ex_ptr).astype(np.int32)
        ix = np.floor((x - raster.x0) / raster.cell).astype(np.int64)
        iy = np.floor((y - raster.y0) / raster.cell).astype(np.int64)
        if ix.min() >= 0 and ix.max() < raster.nx and iy.min() >= 0 and iy.max() < raster.ny:  # the usual case
            r = None
            lin = ix * raster.ny + iy
        else:
            inr = (ix >= 0) & (ix < raster.nx) & (iy >= 0) & (iy < raster.ny)
            r = np.flatnonzero(inr)
            lin = ix[r] * raster.ny + iy[r]
        if raster.W == 1:
            got = raster.inside[:, 0][lin]
            out = got[:, None] if r is None else None
        else:
            got = raster.inside[lin]
            out = got if r is None else None
        if out is None:
            out = np.zeros((M, raster.W), dtype=np.uint64)
            out[r] = got.reshape(len(r), raster.W)
        cnt = raster._ex_cnt[lin]
        has = np.flatnonzero(cnt)
        if len(has):
            c = cnt[has].astype(np.int64)
            pts = np.repeat(has if r is None else r[has], c)
            start = np.repeat(raster.ex_ptr[lin[has]], c)
            offs = np.arange(len(pts)) - np.repeat(np.cumsum(c) - c, c)
            poly = raster.ex_poly[start + offs]
            order = np.argsort(poly, kind="stable")
            poly, pts = poly[order], pts[order]
            bounds = np.searchsorted(poly, np.arange(raster.P + 1))
            for p in np.unique(poly):
                sel = pts[bounds[p] : bounds[p + 1]]
                w, bit = divmod(int(p), 64)
                val = np.uint64(1) << np.uint64(bit)
                hit = shapely.contains_xy(raster.polygons[p], x[sel], y[sel])
                out[sel, w] &= ~val  # exact answer replaces the cell's bit
                out[sel[hit], w] |= val
        if r is not None:
            rest = np.setdiff1d(np.arange(M), r, assume_unique=True)
            for p in range(raster.P):
                hit = shapely.contains_xy(raster.polygons[p], x[rest], y[rest])
                out[rest[hit], p // 64] |= np.uint64(1) << np.uint64(p % 64)
        return out


class _CompiledRaster:
    """The same fill and look-up compiled, GEOS's point-in-polygon included (:mod:`.kernels`), the same bits."""

    @staticmethod
    def fill(raster: MapRaster, inside, bi, pi, interior, coarse_xy, fine_xy, fine_ij, coarse: int, ncy: int) -> None:
        """:meth:`_NumpyRaster.fill` by :func:`.kernels.raster_fill`; keeps the polygons' segment bands for the
        compiled queries (:meth:`MapRaster.compiled_inputs`)."""
        from .kernels import raster_fill

        geom = raster._geom = polygon_segment_bands(raster.polygons)
        bi, pi = bi.astype(np.int64), pi.astype(np.int64)
        raster_fill(inside, bi, pi, interior, *coarse_xy, *fine_xy, coarse, ncy, geom)

    @staticmethod
    def membership(raster: MapRaster, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The raster look-up and GEOS's point-in-polygon for the points in EXACT cells and outside the raster
        (:func:`.kernels.membership_exact`), the same bits."""
        from .kernels import membership_exact

        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        return membership_exact(np.stack([x, y], axis=-1), *raster.compiled_inputs())


#: the map raster's fill and look-up, numpy and compiled
RASTER = Stage("map raster", numpy=_NumpyRaster, numba=_CompiledRaster)


SEGMENTS_PER_BAND = 2  # y-bands per polygon: about one per this many segments (at most MAX_BANDS)
MAX_BANDS = 512


def polygon_segment_bands(polygons: np.ndarray):
    """The polygons' segments indexed by y-bands, for the compiled point-in-polygon (:func:`.kernels._contains`):
    (bounds (n, 4), band (n, 3) = first band, number of bands, band height, band_ptr, band_seg, vx, vy). Band b
    of polygon q covers y in [ymin + b h, ymin + (b + 1) h) (the last one up to ymax) and lists every segment
    (vertex i - 1 -> i of any ring) whose y-range meets it, by the same floor formula as the query, so the band
    of a point holds every segment that spans the point's y (floor and IEEE subtraction / division are
    monotone)."""
    n = len(polygons)
    bounds = np.ascontiguousarray(shapely.bounds(polygons), dtype=np.float64).reshape(n, 4)
    rings, ring_poly = shapely.get_rings(polygons, return_index=True)
    xy, vert_ring = shapely.get_coordinates(rings, return_index=True)
    vx = np.ascontiguousarray(xy[:, 0], dtype=np.float64)
    vy = np.ascontiguousarray(xy[:, 1], dtype=np.float64)
    # segment i - 1 -> i for every i whose predecessor is in the same ring
    seg = np.flatnonzero(vert_ring[1:] == vert_ring[:-1]) + 1
    seg_poly = ring_poly[vert_ring[seg]]
    n_seg = np.bincount(seg_poly, minlength=n)
    nb = np.clip(n_seg // SEGMENTS_PER_BAND, 1, MAX_BANDS)
    ymin, ymax = bounds[:, 1], bounds[:, 3]
    h = np.where(ymax > ymin, (ymax - ymin) / nb, 1.0)
    first = np.concatenate([[0], np.cumsum(nb)[:-1]]).astype(np.int64)
    sy0 = np.minimum(vy[seg - 1], vy[seg])
    sy1 = np.maximum(vy[seg - 1], vy[seg])
    q = seg_poly
    b0 = np.clip(np.floor((sy0 - ymin[q]) / h[q]).astype(np.int64), 0, nb[q] - 1)
    b1 = np.clip(np.floor((sy1 - ymin[q]) / h[q]).astype(np.int64), 0, nb[q] - 1)
    reps = b1 - b0 + 1
    seg_rep = np.repeat(seg, reps)
    band_of = np.repeat(first[q] + b0, reps) + (np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps))
    order = np.argsort(band_of, kind="stable")
    band_seg = seg_rep[order].astype(np.int64)
    band_ptr = np.zeros(int(nb.sum()) + 1, dtype=np.int64)
    np.cumsum(np.bincount(band_of, minlength=int(nb.sum())), out=band_ptr[1:])
    band = np.stack([first.astype(np.float64), nb.astype(np.float64), h], axis=-1)
    return bounds, np.ascontiguousarray(band), band_ptr, band_seg, vx, vy


def direct_membership(polygons: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The same bitmasks as MapRaster.membership, by testing every polygon (cheaper for few points)."""
    P = len(polygons)
    out = np.zeros((len(x), max(1, (P + 63) // 64)), dtype=np.uint64)
    for p in range(P):
        hit = shapely.contains_xy(polygons[p], x, y)
        out[hit, p // 64] |= np.uint64(1) << np.uint64(p % 64)
    return out
