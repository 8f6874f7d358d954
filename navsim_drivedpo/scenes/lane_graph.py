"""The lane graph the reactive IDM traffic drives on (NAVSIM v2.2 ``NavsimIDMTrafficAgents``, docs/pdms_v2_reactive.md).

NAVSIM's IDM agents read from the nuPlan map API: which LANE / INTERSECTION polygons contain a point
(``is_in_layer``), the lanes / lane connectors containing it (``get_all_map_objects``), each one's baseline
polyline (``baseline_path``) and speed limit. ``MetricScene.map`` keeps only polygons, so this optional block
carries the rest. In a pdm-scene/1 JSON it is the top-level object::

    "lane_graph": {"lanes": [{"token": "lane_a", "baseline": [[x, y], ...], "speed_limit_mps": 13.4}, ...]}

``token`` names a LANE or LANE_CONNECTOR polygon of ``map.polygons`` (its polygon and layer come from
there); ``baseline``: >= 3 global points in driving direction (nuPlan's path builder drops the last point, so
two points would leave no path); ``speed_limit_mps`` optional (null / absent = none, the IDM default 10 m/s).
Lanes are kept in ``map.polygons`` order (nuPlan's table order); INTERSECTION polygons are read from
``map.polygons`` too. Polygons are NOT radius-filtered (NAVSIM queries the whole map).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, List, Optional

import numpy as np

LANE_GRAPH_KEY = "lane_graph"


@dataclass
class LaneGraph:
    """tokens / layers ('LANE' or 'LANE_CONNECTOR') / polygons ((K, 2) exterior rings) / baselines ((B, 2),
    B >= 3) / speed_limits (NaN = none) of the lanes, in map order; intersections: (K, 2) exterior rings."""

    tokens: List[str]
    layers: List[str]
    polygons: List[np.ndarray]
    baselines: List[np.ndarray]
    speed_limits: np.ndarray
    intersections: List[np.ndarray]

    def __len__(self) -> int:
        return len(self.tokens)

    def speed_limit(self, i: int) -> Optional[float]:
        v = float(self.speed_limits[i])
        return None if np.isnan(v) else v


def lane_graph_from_json_dict(d: Dict[str, Any]) -> Optional[LaneGraph]:
    """The ``lane_graph`` block of a parsed pdm-scene/1 document (None when absent)."""
    block = d.get(LANE_GRAPH_KEY)
    if block is None:
        return None
    if not isinstance(block, dict) or not isinstance(block.get("lanes"), list):
        raise ValueError("lane_graph: expected an object with a 'lanes' list")
    spec: Dict[str, Dict[str, Any]] = {}
    for i, lane in enumerate(block["lanes"]):
        if not isinstance(lane, dict) or not isinstance(lane.get("token"), str) or not lane["token"]:
            raise ValueError(f"lane_graph.lanes[{i}].token: expected an object with a non-empty string 'token'")
        tok = lane["token"]
        if tok in spec:
            raise ValueError(f"lane_graph.lanes[{i}].token: duplicate lane '{tok}'")
        try:
            base = np.asarray(lane.get("baseline"), dtype=np.float64)
        except (TypeError, ValueError):
            base = np.zeros((0, 0))
        if base.ndim != 2 or base.shape[1] < 2 or base.shape[0] < 3 or not np.isfinite(base).all():
            raise ValueError(f"lane_graph.lanes[{i}].baseline: expected >= 3 finite [x, y] points")
        sl = lane.get("speed_limit_mps")
        if sl is not None and (
            isinstance(sl, bool) or not isinstance(sl, (int, float)) or not np.isfinite(sl) or sl < 0
        ):
            raise ValueError(f"lane_graph.lanes[{i}].speed_limit_mps: expected null or a number >= 0, got {sl!r}")
        spec[tok] = {"baseline": base[:, :2].copy(), "speed": np.nan if sl is None else float(sl)}
    tokens, layers, polys, bases, speeds, inters = [], [], [], [], [], []
    seen = set()
    for p in d["map"]["polygons"]:
        layer = str(p["layer"]).upper()
        if layer == "INTERSECTION":
            inters.append(np.asarray(p["exterior"], dtype=np.float64))
        elif layer in ("LANE", "LANE_CONNECTOR") and str(p["token"]) in spec and str(p["token"]) not in seen:
            tok = str(p["token"])
            seen.add(tok)
            tokens.append(tok)
            layers.append(layer)
            polys.append(np.asarray(p["exterior"], dtype=np.float64))
            bases.append(spec[tok]["baseline"])
            speeds.append(spec[tok]["speed"])
    missing = sorted(set(spec) - seen)
    if missing:
        raise ValueError(f"lane_graph: lanes without a LANE / LANE_CONNECTOR polygon: {missing}")
    return LaneGraph(tokens, layers, polys, bases, np.array(speeds, dtype=np.float64), inters)


def lane_graph_to_json(graph: LaneGraph) -> Dict[str, Any]:
    """The JSON block of a LaneGraph (polygons stay in ``map.polygons``; :func:`lane_graph_map_polygons` gives
    the ones a radius-filtered map lacks)."""
    lanes = []
    for i, tok in enumerate(graph.tokens):
        lanes.append(
            {"token": tok, "baseline": np.asarray(graph.baselines[i]).tolist(), "speed_limit_mps": graph.speed_limit(i)}
        )
    return {"lanes": lanes}


def lane_graph_map_polygons(graph: LaneGraph, polygons: List[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """The pdm-scene/1 ``map.polygons`` entries the lane graph needs beyond ``polygons`` (a scene's
    radius-filtered map): its LANE / LANE_CONNECTOR polygons whose token is missing (without a roadblock id, so
    the importer's drivable map leaves them out again) and its INTERSECTION rings not already there (tokens
    ``lane_graph_intersection_<i>``; outside the map radius, the importer drops them from the drivable map)."""
    have = {str(p["token"]) for p in polygons if str(p.get("layer", "")).upper() in ("LANE", "LANE_CONNECTOR")}
    inters = [
        np.asarray(p["exterior"], np.float64) for p in polygons if str(p.get("layer", "")).upper() == "INTERSECTION"
    ]
    out: List[Dict[str, Any]] = []
    for tok, layer, poly in zip(graph.tokens, graph.layers, graph.polygons):
        if tok not in have:
            out.append({"token": tok, "layer": layer, "exterior": np.asarray(poly).tolist()})
    for i, ring in enumerate(graph.intersections):
        ring = np.asarray(ring, np.float64)
        if not any(r.shape == ring.shape and np.array_equal(r, ring) for r in inters):
            out.append({"token": f"lane_graph_intersection_{i}", "layer": "INTERSECTION", "exterior": ring.tolist()})
    return out
