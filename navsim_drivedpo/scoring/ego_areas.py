"""Ego areas per (candidate, step): MULTIPLE_LANES, NON_DRIVABLE_AREA, ONCOMING_TRAFFIC (docs/pdms.md §8).

Point-in-polygon is strict (boundary points are outside), as ``shapely.contains_xy`` in NAVSIM. Membership
of every box point in every map polygon comes from the scene's MapRaster as bitmasks (exactly shapely's
answers); the three areas are then bit operations:

* MULTIPLE_LANES: more than one lane has a corner inside, and no lane has all four corners inside;
* NON_DRIVABLE_AREA: fewer than four corners are each inside some drivable polygon;
* ONCOMING_TRAFFIC: the box centre is inside no on-route lane.
"""

from __future__ import annotations

from typing import Tuple

import numpy as np

from ..simulation.backend import Stage
from .polygon_raster import direct_membership
from .scene_context import ScoringContext

DIRECT_BELOW = 20000  # points (~100 proposals)


def _mask(indices: np.ndarray, words: int) -> np.ndarray:
    m = np.zeros(words, dtype=np.uint64)
    for i in indices:
        m[int(i) // 64] |= np.uint64(1) << np.uint64(int(i) % 64)
    return m


_BYTE_BITS = np.array([bin(i).count("1") for i in range(256)], dtype=np.int64)


def _popcount(x: np.ndarray) -> np.ndarray:
    """Set bits of uint64 words, summed over the last axis."""
    if hasattr(np, "bitwise_count"):  # numpy >= 2.0
        return np.bitwise_count(x).astype(np.int64).sum(axis=-1)
    b = np.ascontiguousarray(x).view(np.uint8).reshape(x.shape[:-1] + (-1,))  # numpy 1.x (NAVSIM's 1.23)
    return _BYTE_BITS[b].sum(axis=-1)


class _NumpyAreas:
    """The three areas from membership bitmasks by numpy bit operations (the reference form)."""

    @staticmethod
    def flags(member: np.ndarray, drivable: np.ndarray, lanes: np.ndarray, route: np.ndarray):
        """member (P, T, 5, W) uint64 bitmasks of the box points; drivable / lanes / route (W,) polygon masks ->
        (multiple_lanes, non_drivable, oncoming), each (P, T) bool."""
        corners = member[:, :, :4]
        covered = (corners & drivable).any(axis=-1)  # (P, T, 4)
        non_drivable = covered.sum(axis=-1) < 4
        lane_bits = corners & lanes
        any_corner = lane_bits[:, :, 0] | lane_bits[:, :, 1] | lane_bits[:, :, 2] | lane_bits[:, :, 3]
        all_corners = lane_bits[:, :, 0] & lane_bits[:, :, 1] & lane_bits[:, :, 2] & lane_bits[:, :, 3]
        multiple = (_popcount(any_corner) > 1) & ~all_corners.any(axis=-1)
        oncoming = ~((member[:, :, 4] & route).any(axis=-1))
        return multiple, non_drivable, oncoming

    @staticmethod
    def raster_flags(ctx: ScoringContext, coords: np.ndarray, drivable, lanes, route):
        """The areas of box coordinates (P, T, 5, 2) through the scene's MapRaster (built on first use)."""
        P, T = coords.shape[:2]
        pts = coords.reshape(-1, 2)
        member = ctx.map_raster().membership(pts[:, 0], pts[:, 1], backend="numpy")
        return _NumpyAreas.flags(member.reshape(P, T, 5, -1), drivable, lanes, route)


class _CompiledAreas:
    """The same areas by compiled raster look-ups and bit tests (:mod:`.kernels`)."""

    @staticmethod
    def flags(member: np.ndarray, drivable: np.ndarray, lanes: np.ndarray, route: np.ndarray):
        from .kernels import area_flags

        return area_flags(member, drivable, lanes, route)

    @staticmethod
    def raster_flags(ctx: ScoringContext, coords: np.ndarray, drivable, lanes, route):
        if not len(ctx.polygons):  # no polygon: every bitmask is 0
            P, T = coords.shape[:2]
            pts = coords.reshape(-1, 2)
            member = ctx.map_raster().membership(pts[:, 0], pts[:, 1], backend="numba")
            return _CompiledAreas.flags(member.reshape(P, T, 5, -1), drivable, lanes, route)
        from .kernels import area_flags_exact

        raster = ctx.map_raster("numba")
        return area_flags_exact(np.ascontiguousarray(coords), *raster.compiled_inputs(), drivable, lanes, route)


#: the ego areas, numpy and compiled
AREAS = Stage("ego areas", numpy=_NumpyAreas, numba=_CompiledAreas)


def ego_areas(
    ctx: ScoringContext, coords: np.ndarray, backend: str = "numpy"
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """coords (P, T, 5, 2) -> (multiple_lanes, non_drivable, oncoming), each (P, T) bool. ``backend`` "numba":
    compiled raster look-up and bit tests (:mod:`.kernels`), the same answers."""
    P, T = coords.shape[:2]
    pts = coords.reshape(-1, 2)
    direct = len(pts) < DIRECT_BELOW and ctx.raster is None  # a few proposals: the raster would not pay off
    W = max(1, (len(ctx.polygons) + 63) // 64)
    drivable, lanes, route = _mask(ctx.drivable_idx, W), _mask(ctx.lane_idx, W), _mask(ctx.route_lane_idx, W)
    areas = AREAS(backend)
    if direct:
        member = direct_membership(ctx.polygons, pts[:, 0], pts[:, 1]).reshape(P, T, 5, W)
        return areas.flags(member, drivable, lanes, route)
    return areas.raster_flags(ctx, coords, drivable, lanes, route)
