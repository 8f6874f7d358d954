"""Ground map of the synthetic camera renderer (``synthetic/cameras.py``): the drivable area, kerbs and lane
markings of a LocalWorld's map as BEV label rasters in the local frame (x forward, y left, metres), looked up by
inverse projection of the camera pixels onto the ground.

Labels: ``LABEL_GRASS`` 0, ``LABEL_ROAD`` 1, ``LABEL_KERB`` 2 (a 0.3 m strip outside every road edge),
``LABEL_WHITE`` 3 (edge lines 0.15 m inside the edge, dashed dividers between same-direction lanes, 3 m dash /
7 m gap, stop lines and other paint), ``LABEL_YELLOW`` 4 (the centre line between opposite directions); lines
are 0.2 m wide."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Sequence, Tuple

import numpy as np

LABEL_GRASS, LABEL_ROAD, LABEL_KERB, LABEL_WHITE, LABEL_YELLOW = 0, 1, 2, 3, 4
KERB_WIDTH, LINE_WIDTH = 0.3, 0.2
DASH, GAP = 3.0, 7.0


def _raster_nonzero(rings: Sequence[np.ndarray], x0: float, y0: float, res: float, H: int, W: int) -> np.ndarray:
    """(H, W) bool: cell centres inside the union of ``rings`` (nonzero winding; rings any orientation are
    made counter-clockwise so overlapping rings union). Row i, column j has its centre at
    (x0 + (j + 0.5) res, y0 + (i + 0.5) res)."""
    P, Q = [], []
    for r in rings:
        r = np.asarray(r, np.float64).reshape(-1, 2)
        if len(r) < 3:
            continue
        area = np.sum(r[:, 0] * np.roll(r[:, 1], -1) - np.roll(r[:, 0], -1) * r[:, 1])
        if area < 0:
            r = r[::-1]
        P.append(r)
        Q.append(np.roll(r, -1, 0))
    if not P:
        return np.zeros((H, W), bool)
    P, Q = np.concatenate(P), np.concatenate(Q)
    fx, fy = (P[:, 0] - x0) / res - 0.5, (P[:, 1] - y0) / res - 0.5
    gx, gy = (Q[:, 0] - x0) / res - 0.5, (Q[:, 1] - y0) / res - 0.5
    lo = np.clip(np.ceil(np.minimum(fy, gy)), 0, H).astype(np.int64)
    hi = np.clip(np.ceil(np.maximum(fy, gy)), 0, H).astype(np.int64)
    n = hi - lo
    keep = n > 0
    if not keep.any():
        return np.zeros((H, W), bool)
    fx, fy, gx, gy, lo, n = fx[keep], fy[keep], gx[keep], gy[keep], lo[keep], n[keep]
    e = np.repeat(np.arange(len(n)), n)
    rows = lo[e] + np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    t = (rows - fy[e]) / (gy - fy)[e]
    xc = fx[e] + t * (gx - fx)[e]
    cols = np.clip(np.ceil(xc), 0, W).astype(np.int64)
    w = np.sign(gy - fy)[e]
    r0, r1, c0, c1 = int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(min(cols.max(), W - 1)) + 1
    if c0 >= W:
        return np.zeros((H, W), bool)
    h, wd = r1 - r0, c1 - c0
    acc = np.bincount((rows - r0) * (wd + 1) + np.minimum(cols, c1) - c0, weights=w, minlength=h * (wd + 1)).reshape(
        h, wd + 1
    )
    out = np.zeros((H, W), bool)
    out[r0:r1, c0:c1] = np.abs(np.cumsum(acc[:, :wd], axis=1)) > 0.5
    return out


@dataclass
class GroundMap:
    """Ground labels (``LABEL_*``) of the local frame as BEV rasters, coarse first, finer ones overriding.

    layers: list of (x0, y0, res, labels (H, W) uint8); cell (i, j) centre at (x0 + (j + .5) res,
    y0 + (i + .5) res) [m]."""

    layers: List[Tuple[float, float, float, np.ndarray]] = field(default_factory=list)

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Labels (uint8, same shape as x) at local-frame points (x, y) [m]; grass outside every layer."""
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        out = np.zeros(x.shape, np.uint8)
        have = np.zeros(x.shape, bool)
        for x0, y0, res, lab in self.layers[::-1]:  # finest first
            H, W = lab.shape
            j = np.floor((x - x0) * (1.0 / res))
            i = np.floor((y - y0) * (1.0 / res))
            ok = (i >= 0) & (i < H) & (j >= 0) & (j < W) & ~have
            flat = np.where(ok, i * W + j, 0).astype(np.int64)
            out = np.where(ok, lab.ravel().take(flat), out)
            have |= ok
        return out


def _offset(poly: np.ndarray, lat: float) -> np.ndarray:
    """Polyline (K, 2) offset by ``lat`` metres to its left (vertex normals from central differences)."""
    d = np.gradient(poly, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    return poly + lat * np.stack([-d[:, 1], d[:, 0]], 1)


def _strip(poly: np.ndarray, a: float, b: float) -> np.ndarray:
    """Ring of the band between lateral offsets a < b (left positive) of a polyline."""
    return np.concatenate([_offset(poly, a), _offset(poly, b)[::-1]], 0)


def _dashes(poly: np.ndarray, dash: float = DASH, gap: float = GAP) -> List[np.ndarray]:
    """Pieces of a polyline: [k (dash + gap), k (dash + gap) + dash] in arc length from its start."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    out = []
    for a in np.arange(0.0, s[-1], dash + gap):
        b = min(a + dash, s[-1])
        ss = np.concatenate([[a], s[(s > a) & (s < b)], [b]])
        out.append(np.stack([np.interp(ss, s, poly[:, 0]), np.interp(ss, s, poly[:, 1])], 1))
    return [p for p in out if len(p) >= 2 and np.linalg.norm(p[-1] - p[0]) > 0.1]


def lane_edges(map_objects) -> List[Tuple[str, np.ndarray]]:
    """Classified lane edges: (kind, polyline (K, 2) local [m]) with kind 'edge' (road edge: kerb + solid white;
    polyline oriented with the road on its LEFT), 'dashed' (same-direction divider, once) or 'yellow' (opposite
    directions).

    Synthetic LANE rings are ``RefPath.band`` rings: right edge (n points, along the road's reference path) then
    left edge reversed; lanes side by side in one roadblock drive the same way, in two roadblocks opposite ways."""
    import shapely

    lanes = [o for o in map_objects if o.layer == "LANE"]
    polys = [shapely.Polygon(o.exterior) for o in lanes]
    drivable = shapely.union_all(
        [shapely.Polygon(o.exterior) for o in map_objects if o.layer in ("ROADBLOCK", "INTERSECTION", "CARPARK_AREA")]
    )
    out: List[Tuple[str, np.ndarray]] = []
    for k, o in enumerate(lanes):
        ring = np.asarray(o.exterior, np.float64)
        n = len(ring) // 2
        if n < 2:
            continue
        right, left_back = ring[:n], ring[n:]  # both oriented with the lane on their left
        for edge, is_left in ((right, False), (left_back, True)):
            m = len(edge) // 2
            d = edge[min(m + 1, len(edge) - 1)] - edge[max(m - 1, 0)]
            d = d / max(np.linalg.norm(d), 1e-9)
            probe = edge[m] + 0.8 * np.array([d[1], -d[0]])  # outward = right of the edge direction
            other = [j for j, p in enumerate(polys) if j != k and p.contains(shapely.Point(probe))]
            if other:
                if lanes[other[0]].roadblock_id != o.roadblock_id:
                    out.append(("yellow", edge))  # synthetic roads: a side-by-side roadblock is the other direction
                elif is_left:
                    out.append(("dashed", edge[::-1]))  # once per divider (the right lane's left edge)
            elif not drivable.contains(shapely.Point(probe)):
                out.append(("edge", edge))
    return out


def build_ground_map(
    map_objects, extra_white: Sequence[np.ndarray] = (), center: Tuple[float, float] = (0.0, 0.0)
) -> GroundMap:
    """Rasterise the drivable area, kerbs and markings of a LocalWorld's map (local frame).

    ``extra_white``: additional painted rings (stop lines, zebra stripes). ``center``: local (x, y) [m] the
    fine raster (0.1 m, x -35..+70 m, y -40..+40 m around it) is centred on; the coarse raster (0.4 m) covers
    x -60..+260 m, y -160..+160 m."""
    drivable = [np.asarray(o.exterior) for o in map_objects if o.layer in ("ROADBLOCK", "INTERSECTION", "CARPARK_AREA")]
    edges = lane_edges(map_objects)
    layers = []
    cx, cy = center
    for xa, xb, ya, yb, res in (
        (cx - 60, cx + 260, cy - 160, cy + 160, 0.4),
        (cx - 35, cx + 70, cy - 40, cy + 40, 0.1),
    ):
        g = max(1.0, 1.5 * res / LINE_WIDTH)  # the coarse raster widens lines to 1.5 cells (no dotted far lines)
        kerb, white, yellow = [], list(extra_white), []
        for kind, e in edges:
            if kind == "edge":
                kerb.append(_strip(e, -max(KERB_WIDTH, 1.5 * res), 0.0))
                white.append(_strip(e, 0.15, 0.15 + 0.2 * g))
            elif kind == "yellow":
                yellow.append(_strip(e, -g * LINE_WIDTH / 2, g * LINE_WIDTH / 2))
            else:
                white += [_strip(p, -g * LINE_WIDTH / 2, g * LINE_WIDTH / 2) for p in _dashes(e)]
        W, H = int(round((xb - xa) / res)), int(round((yb - ya) / res))
        lab = np.zeros((H, W), np.uint8)
        for rings, label in ((drivable, LABEL_ROAD), (kerb, LABEL_KERB), (white, LABEL_WHITE), (yellow, LABEL_YELLOW)):
            lab[_raster_nonzero(rings, xa, ya, res, H, W)] = label
        layers.append((xa, ya, res, lab))
    return GroundMap(layers)
