"""The geometry and map queries of NAVSIM v2.2's reactive IDM agents (nuPlan's ``observation/idm/*``).

:func:`box_polygon` (nuPlan ``OrientedBox.geometry``), :class:`Path` (``InterpolatedPath``: progress in m along
(x, y, heading) waypoints, global frame), :class:`Baseline` (a lane baseline's nearest pose / arc length) and
:class:`LaneMap` (the ``NuPlanMap`` queries over a :class:`LaneGraph`: containing lane, starting segment).
:mod:`.traffic_idm` runs the agents on them and re-exports these names.
"""

from __future__ import annotations

import math
from typing import List, Optional, Tuple

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from ..scenes.lane_graph import LaneGraph


def principal_value(a):
    """nuPlan ``principal_value``: (a + pi) mod 2 pi - pi."""
    return (a - (-np.pi)) % (2 * np.pi) + (-np.pi)


def box_polygon(x: float, y: float, h: float, length: float, width: float) -> Polygon:
    """nuPlan ``OrientedBox.geometry``: corners FL, RL, RR, FR via ``translate_longitudinally_and_laterally``."""
    hl, hw = length / 2.0, width / 2.0
    half_pi = np.pi / 2.0
    cl, sl = np.cos(h + half_pi), np.sin(h + half_pi)
    c, s = np.cos(h), np.sin(h)
    pts = []
    for lon, lat in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)):
        pts.append((x + ((lat * cl) + (lon * c)), y + ((lat * sl) + (lon * s))))
    return Polygon(pts)


class Path:
    """nuPlan ``InterpolatedPath`` built by ``create_path_from_se2`` from (x, y, heading) waypoints."""

    def __init__(self, states: np.ndarray):
        states = np.asarray(states, dtype=np.float64)
        xs, ys = states[:, 0], states[:, 1]
        dx, dy = np.diff(xs), np.diff(ys)
        d = np.concatenate(([dx], [dy]), axis=0)
        progress = np.cumsum(np.append(0, np.sqrt(np.add.reduce(d * d, axis=0))))
        repeated = np.isclose(np.diff(progress), 0.0)
        keep = np.flatnonzero(~repeated)  # zip() with the (K-1)-long mask: the last waypoint is always dropped
        if len(keep) < 2:
            raise ValueError("IDM path needs >= 2 waypoints after nuPlan's filtering (baseline of >= 3 points)")
        self.progress = progress[keep]
        self.xy = states[keep, :2].copy()
        self.heading = states[keep, 2].copy()
        self._lin = np.stack([self.progress, self.xy[:, 0], self.xy[:, 1]], axis=1)
        self._ang = np.unwrap(self.heading[:, None], axis=0)

    @property
    def start(self) -> float:
        return float(self.progress[0])

    @property
    def end(self) -> float:
        return float(self.progress[-1])

    def states_at(self, progresses) -> np.ndarray:
        """(Q, 4) progress, x, y, heading at the given progresses (interp1d + AngularInterpolator)."""
        q = np.asarray(progresses, dtype=np.float64).reshape(-1)
        if q.min() < self.start or q.max() > self.end:
            raise ValueError("progress exceeds path")
        # one searchsorted for both interpolators (the same bracket and arithmetic as interp1d's)
        j = np.clip(np.searchsorted(self.progress, q), 1, len(self.progress) - 1)
        lo = j - 1
        k_lo = self.progress[lo]
        span = (self.progress[j] - k_lo)[:, None]
        dq = (q - k_lo)[:, None]
        lin = (self._lin[j] - self._lin[lo]) / span * dq + self._lin[lo]
        ang = principal_value((self._ang[j] - self._ang[lo]) / span * dq + self._ang[lo])
        return np.concatenate([lin, ang], axis=1)

    def sampled(self) -> np.ndarray:
        return np.concatenate([self.progress[:, None], self.xy, self.heading[:, None]], axis=1)

    def trim_up_to(self, p: float) -> np.ndarray:
        """``trim_path_up_to_progress``: (M, 4) rows."""
        cut = self.states_at([p])
        idx = np.flatnonzero(self.progress > p)
        if idx.size > 0:
            return np.concatenate([cut, self.sampled()[idx[0] :]], axis=0)
        return self.sampled()[-2:]

    def trim(self, start: float, end: float) -> np.ndarray:
        """``trim_path``: (M, 4) rows."""
        se = self.states_at([start, end])
        front = np.flatnonzero(self.progress > start)
        tail = np.flatnonzero(self.progress < end)
        if front.size == 0:
            return self.sampled()[-2:]
        if tail.size == 0:
            return self.sampled()[:2]
        return np.concatenate([se[:1], self.sampled()[front[0] : tail[-1] + 1], se[1:]], axis=0)


class Baseline:
    """nuPlan ``NuPlanPolylineMapObject`` of a lane baseline: discrete path, nearest pose / arc length."""

    def __init__(self, xy: np.ndarray, heading_distance: float = 0.5):
        self.line = LineString(np.asarray(xy, dtype=np.float64))
        coords = np.asarray(self.line.coords)
        v = np.diff(coords, axis=0)
        ang = np.arctan2(v.T[1], v.T[0])
        ang = np.append(ang, ang[-1])
        self.discrete = np.concatenate([coords[:, :2], ang[:, None]], axis=1)
        self._hd = heading_distance

    def nearest_arc_length(self, x: float, y: float) -> float:
        return self.line.project(Point(x, y))

    def nearest_pose(self, x: float, y: float) -> Tuple[float, float, float]:
        arc = self.nearest_arc_length(x, y)
        s1 = self.line.interpolate(arc)
        s2 = self.line.interpolate(arc + self._hd)
        if s1 == s2:
            s2 = self.line.interpolate(arc - self._hd)
            heading = math.atan2(s1.y - s2.y, s1.x - s2.x)
        else:
            heading = math.atan2(s2.y - s1.y, s2.x - s1.x)
        return s1.x, s1.y, heading


class LaneMap:
    """The map queries of nuPlan's ``NuPlanMap`` that the IDM agents use, over a :class:`LaneGraph`."""

    def __init__(self, graph: LaneGraph, heading_distance: float = 0.5):
        self.graph = graph
        self.lane_polys = [Polygon(p) for p in graph.polygons]
        self.inter_polys = [Polygon(p) for p in graph.intersections]
        self.baselines = [Baseline(b, heading_distance) for b in graph.baselines]
        self.is_lane = np.array([layer == "LANE" for layer in graph.layers], dtype=bool)

    def _containing(self, x: float, y: float, lanes: bool) -> List[int]:
        pt = Point(x, y)
        return [i for i, p in enumerate(self.lane_polys) if self.is_lane[i] == lanes and p.contains(pt)]

    def in_lane(self, x: float, y: float) -> bool:
        return len(self._containing(x, y, True)) > 0

    def in_intersection(self, x: float, y: float) -> bool:
        pt = Point(x, y)
        return any(p.contains(pt) for p in self.inter_polys)

    def starting_segment(self, x: float, y: float, h: float) -> Tuple[Optional[int], Optional[float]]:
        """nuPlan ``get_starting_segment``: (lane index, progress) or (None, None)."""
        if self.in_lane(x, y):
            segs = self._containing(x, y, True)
        elif self.in_intersection(x, y):
            segs = self._containing(x, y, False)
        else:
            return None, None
        if not segs:
            return None, None
        diff = [self.baselines[i].nearest_pose(x, y)[2] - h for i in segs]
        best = segs[int(np.argmin(np.abs(diff)))]
        return best, self.baselines[best].nearest_arc_length(x, y)
