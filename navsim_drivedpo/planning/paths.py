"""Paths PDM-Closed follows: the centreline and its lateral offsets (NAVSIM v1.1 ``PDMPath`` semantics).

A path is a polyline of (x, y, heading) poses. Progress is the cumulative Euclidean length of the
polyline; poses at a given progress come from linear interpolation (scipy ``interp1d``) of the poses
with headings unwrapped along the path, the result clipped to [1e-5, length] and the heading wrapped
back with ``atan2(sin, cos)``. Offsets shift every pose along its left normal.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import shapely
from scipy.interpolate import interp1d
from shapely.ops import substring as _shapely_substring

from ..common.geometry import wrap_angle  # noqa: F401  (re-exported; the one home of angle helpers)


class PlannerPath:
    """A path for PDM-Closed proposals. ``poses`` (N, 3) global (x, y, heading), N >= 2."""

    def __init__(self, poses: np.ndarray):
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) < 2:
            raise ValueError(f"path: expected (N >= 2, 3) poses, got {poses.shape}")
        self.poses = poses
        unwrapped = poses.copy()
        unwrapped[:, 2] = np.unwrap(unwrapped[:, 2], axis=0)
        self._unwrapped = unwrapped
        steps = np.concatenate(([np.diff(poses[:, 0])], [np.diff(poses[:, 1])]), axis=0, dtype=np.float64)
        self.progress = np.cumsum(np.append(0.0, np.linalg.norm(steps, axis=0)), dtype=np.float64)
        self.linestring = shapely.LineString(unwrapped[:, :2])
        self._interp = interp1d(self.progress, unwrapped, axis=0)

    @property
    def length(self) -> float:
        return float(self.progress[-1])

    def project(self, points) -> np.ndarray:
        """Progress [m] of the nearest point(s) on the polyline (shapely ``line_locate_point``)."""
        return shapely.line_locate_point(self.linestring, points)

    def interpolate(self, distances: Sequence[float]) -> np.ndarray:
        """(K,) progress values -> (K, 3) poses (clipped to [1e-5, length], heading wrapped, NaN -> 0)."""
        d = np.clip(np.asarray(distances, dtype=np.float64), 1e-5, self.length)
        out = self._interp(d)
        # a contiguous copy: numpy 1.23's AVX-512 sin / cos pick their SIMD or their scalar (C library) loop by
        # whether the output buffer lies inside the input's stride range, so a strided column could be wrapped
        # one way or the other (an ulp apart) depending on where the allocator put the result
        out[..., 2] = wrap_angle(np.ascontiguousarray(out[..., 2]))
        out[np.isnan(out)] = 0.0
        return out

    def substring(self, start: float, end: float):
        """Polyline between two progress values: the path's own vertices in [start, end] when there are at
        least two of them, otherwise shapely's exact substring."""
        start = float(np.clip(start, 0.0, self.length))
        end = float(np.clip(end, 0.0, self.length))
        inside = (start <= self.progress) & (self.progress <= end)
        coords = self._unwrapped[inside, :2]
        if len(coords) > 1:
            return shapely.LineString(coords)
        return _shapely_substring(self.linestring, start, end)

    def offset(self, lateral: float) -> "PlannerPath":
        """A parallel path ``lateral`` metres to the left (negative: right) of every pose."""
        theta = self.poses[:, 2] + np.pi / 2
        shifted = np.stack(
            [self.poses[:, 0] + np.cos(theta) * lateral, self.poses[:, 1] + np.sin(theta) * lateral, self.poses[:, 2]],
            axis=1,
        )
        return PlannerPath(shifted)
