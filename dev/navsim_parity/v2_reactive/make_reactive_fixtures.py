#!/usr/bin/env python3
"""Golden EPDMS fixtures from the REAL NAVSIM v2.2 with REACTIVE IDM traffic (``NavsimIDMTrafficAgents``).

Every candidate is submitted alone to ``navsim.evaluate.pdm_score.pdm_score`` with ``PDMSimulator``, the
``pdm_scorer.yaml`` scorer (human_penalty_filter True) and ``NavsimIDMTrafficAgents`` configured as
``config/common/traffic_agents_policy/navsim_IDM_traffic_agents.yaml`` (``traffic_agents_policy.reactive``,
what ``run_pdm_score.py`` uses for both stages). Metric cache: ``../v2/navsim_v2_from_json.py`` (imported).

Map stand-in: the policy calls ``get_maps_api(map_root, version, name)``; this module replaces that name in
``navsim.traffic_agents_policies.navsim_IDM_traffic_agents`` by a function returning ``LaneGraphMapApi``, a
stand-in of ``NuPlanMap`` for the calls the IDM code makes: ``is_in_layer`` (LANE / INTERSECTION polygons
``contains``), ``get_all_map_objects`` (LANE / LANE_CONNECTOR polygons containing the point, table order),
``get_map_object``; lanes carry nuPlan's own ``NuPlanPolylineMapObject`` as ``baseline_path`` (built from the
scene's ``lane_graph`` block), ``speed_limit_mps``, no outgoing edges / traffic lights / stop lines (never
read: the metric cache has no ``traffic_light_status``).

    PY=$REF_V2/venv/bin/python
    $PY dev/navsim_parity/v2_reactive/make_reactive_fixtures.py --navsim $REF_V2/navsim \\
        --nuplan $REF_V2/nuplan-devkit --scenes tests/fixtures/navsim_v2_reactive/scenes \\
        --candidates tests/fixtures/navsim/candidates_small.npy --interval 0.5 --out tests/fixtures/navsim_v2_reactive

Output ``<out>/<scene>.npz``: the ``../v2/make_v2_fixtures.py`` per-candidate columns (nc dac ddc tlc ep ttc
lk hc ec score pdm_score progress_raw valid, ``human_*``) plus the IDM world of each candidate:
``veh_tokens`` (V,) current-frame vehicles, ``veh_present`` (N, V, 41), ``veh_poses`` (N, V, 41, 3) box-centre
poses of the vehicles in the observation the scorer got (step 0 = current frame).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Dict

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "v2"))

import make_v2_fixtures as mv2  # noqa: E402
import navsim_v2_from_json as nv2  # noqa: E402

IDM_CONFIG = dict(
    target_velocity=10,
    min_gap_to_lead_agent=1.0,
    headway_time=1.5,
    accel_max=1.0,
    decel_max=2.0,
    open_loop_detections_types=[],
    minimum_path_length=20,
    planned_trajectory_samples=None,
    planned_trajectory_sample_interval=None,
    radius=100,
    add_open_loop_parked_vehicles=True,
    idm_snap_threshold=3.0,
)


class _Lane:
    def __init__(self, token, layer, polygon, baseline_xy, speed_limit):
        import pandas as pd
        from nuplan.common.maps.nuplan_map.polyline_map_object import NuPlanPolylineMapObject
        from shapely.geometry import LineString

        self.id = token
        self.layer = layer
        self.polygon = polygon
        self.baseline_path = NuPlanPolylineMapObject(pd.Series({"fid": token, "geometry": LineString(baseline_xy)}))
        self.speed_limit_mps = speed_limit
        self.outgoing_edges = []
        self.stop_lines = []

    def has_traffic_lights(self) -> bool:
        return False


class LaneGraphMapApi:
    """Stand-in of ``NuPlanMap`` for the IDM agents (see the module docstring)."""

    def __init__(self, scene: Dict):
        from nuplan.common.maps.maps_datatypes import SemanticMapLayer
        from shapely.geometry import Polygon

        spec = {str(l["token"]): l for l in scene["lane_graph"]["lanes"]}
        self._lanes = {SemanticMapLayer.LANE: [], SemanticMapLayer.LANE_CONNECTOR: []}
        self._inter = []
        seen = set()
        for p in scene["map"]["polygons"]:
            layer = str(p["layer"]).upper()
            poly = Polygon(p["exterior"], holes=p.get("holes") or None)
            if layer == "INTERSECTION":
                self._inter.append(poly)
            elif layer in ("LANE", "LANE_CONNECTOR") and str(p["token"]) in spec and str(p["token"]) not in seen:
                seen.add(str(p["token"]))
                lane = spec[str(p["token"])]
                b = np.asarray(lane["baseline"], dtype=np.float64)[:, :2]
                self._lanes[SemanticMapLayer[layer]].append(
                    _Lane(str(p["token"]), layer, poly, b, lane.get("speed_limit_mps"))
                )

    def is_in_layer(self, point, layer) -> bool:
        from nuplan.common.maps.maps_datatypes import SemanticMapLayer
        from shapely.geometry import Point

        pt = Point(point.x, point.y)
        if layer == SemanticMapLayer.INTERSECTION:
            return any(p.contains(pt) for p in self._inter)
        return any(l.polygon.contains(pt) for l in self._lanes.get(layer, []))

    def get_all_map_objects(self, point, layer):
        from shapely.geometry import Point

        pt = Point(point.x, point.y)
        return [l for l in self._lanes.get(layer, []) if l.polygon.contains(pt)]

    def get_map_object(self, object_id, layer):
        for l in self._lanes.get(layer, []):
            if l.id == object_id:
                return l
        return None


def build_reactive_policy(sampling, scene):
    import navsim.traffic_agents_policies.navsim_IDM_traffic_agents as idm_mod
    from navsim.planning.simulation.observation.navsim_idm_agents import NavsimIDMAgents

    api = LaneGraphMapApi(scene)
    idm_mod.get_maps_api = lambda *args, **kwargs: api
    return idm_mod.NavsimIDMTrafficAgents(sampling, NavsimIDMAgents(**IDM_CONFIG))


def vehicle_world(tracks, tokens):
    """(V, 41) present and (V, 41, 3) box-centre poses of the given vehicle tokens in 41 DetectionsTracks."""
    from nuplan.common.actor_state.tracked_objects_types import TrackedObjectType

    V, T = len(tokens), len(tracks)
    present = np.zeros((V, T), dtype=bool)
    poses = np.zeros((V, T, 3))
    index = {t: i for i, t in enumerate(tokens)}
    for t, dt in enumerate(tracks):
        for obj in dt.tracked_objects.get_tracked_objects_of_type(TrackedObjectType.VEHICLE):
            i = index.get(obj.track_token)
            if i is not None:
                present[i, t] = True
                poses[i, t] = (obj.center.x, obj.center.y, obj.center.heading)
    return present, poses


def score_scene(path: str, candidates: np.ndarray, interval: float) -> Dict[str, np.ndarray]:
    from nuplan.common.actor_state.tracked_objects_types import TrackedObjectType
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.common.dataclasses import Trajectory

    scene = nv2.load_scene(path)
    mc = nv2.build_metric_cache_v2(path)
    prev = nv2.previous_frame(scene)
    cand_sampling = TrajectorySampling(time_horizon=4, interval_length=interval)
    sampling, simulator, scorer, _ = mv2.build_objects(True)
    policy = build_reactive_policy(sampling, scene)
    veh_tokens = [
        o.track_token
        for o in mc.current_tracked_objects[0].tracked_objects.get_tracked_objects_of_type(TrackedObjectType.VEHICLE)
    ]
    captured: Dict[str, object] = {}
    orig_env = policy.simulate_environment

    def _env(states, metric_cache):
        out = orig_env(states, metric_cache)
        captured.setdefault("tracks", out)  # the candidate's world (the human's comes second)
        return out

    orig_score = mv2.capture_progress(scorer, captured)
    policy.simulate_environment = _env
    N = len(candidates)
    cols = {k: np.full(N, np.nan) for k in mv2.ROW_COLUMNS}
    valid = np.zeros(N, dtype=bool)
    vp = np.zeros((N, len(veh_tokens), 41), dtype=bool)
    vpose = np.zeros((N, len(veh_tokens), 41, 3))
    objects = (sampling, simulator, scorer, policy)
    t0 = time.time()
    for i in range(N):
        try:
            traj = Trajectory(poses=candidates[i], trajectory_sampling=cand_sampling)
            captured.clear()
            mv2.fill_candidate_row(cols, i, mc, scene, prev, traj, objects, captured)
            vp[i], vpose[i] = vehicle_world(captured["tracks"], veh_tokens)
            valid[i] = True
        except Exception as e:  # recorded as invalid, as NAVSIM's script does
            print(f"  {os.path.basename(path)} candidate {i}: {type(e).__name__}: {e}", file=sys.stderr)
    out: Dict[str, np.ndarray] = dict(cols)
    out["valid"] = valid
    out["veh_tokens"] = np.array(veh_tokens)
    out["veh_present"] = vp
    out["veh_poses"] = vpose
    scorer.score_proposals, policy.simulate_environment = orig_score, orig_env
    hm = mv2.human_metrics(mc, sampling, simulator, scorer, policy)
    for k, v in hm.items():
        out["human_" + k] = np.float64(v)
    out["elapsed_s"] = np.float64(time.time() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    mv2.add_fixture_args(
        ap,
        sample_help="N rows drawn with default_rng(--seed), sorted; stored as anchor_rows, the candidates not stored",
    )
    a = ap.parse_args()
    nv2.setup_reference_paths(a.navsim, a.nuplan)
    import warnings

    warnings.filterwarnings("ignore")
    paths = mv2.scene_paths(a.scenes)
    vocab_sha = nv2.file_sha256(a.candidates)
    cands, rows, cand_sha = mv2.load_candidates(a)

    def finish(res):
        if rows is None:
            res["candidates"] = cands
        else:
            res["anchor_rows"] = rows.astype(np.int64)
            res["vocab_sha256"] = np.array(vocab_sha)

    mv2.write_scene_fixtures(a, paths, len(cands), cand_sha, lambda p: score_scene(p, cands, a.interval), finish)


if __name__ == "__main__":
    main()
