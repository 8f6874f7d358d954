#!/usr/bin/env python
"""PDM-Closed fixtures from the REAL NAVSIM v1.1 ``PDMClosedPlanner`` (numbers only, no NAVSIM code).

Per pdm-scene/1 JSON scene (default: tests/fixtures/scenes_json/*.json):

1. NAVSIM's ``PDMClosedPlanner`` is constructed exactly as ``MetricCacheProcessor.__init__`` does (50 poses /
   40 proposals at 0.1 s, IDM fractions [0.2 .. 1.0], fallback 15 m/s, min gap 1, headway 1.5, accel 1.5,
   decel 3.0, offsets ±1 m, radius 100) and its real ``_get_closed_loop_trajectory`` runs on a
   ``PlannerInput`` like ``MetricCacheProcessor._get_planner_inputs`` builds (history of the current ego
   state and the current-frame detections, traffic lights of iteration 0 = the JSON's red connectors at step
   0). Stand-ins replace only what needs a real nuPlan map: the route-lane dictionary (lane objects with the
   JSON polygons, no speed limit -> NAVSIM's 15 m/s fallback), the starting lane, and the centreline, which
   is the JSON ``centerline`` instead of NAVSIM's Dijkstra over lane baselines (our JSON maps carry no
   baselines / lane graph). ``PDMDrivableMap.from_simulation`` is NAVSIM's own (``navsim_from_json``).
   Route correction (``route_roadblock_correction``) is skipped for the same reason.
2. The 51-state output, the 15 proposals' scores and the planner's internals are saved.
3. A real ``MetricCache`` with that trajectory as ``trajectory`` is written with NAVSIM's own ``dump()``
   (lzma pickle) to a temp dir, reloaded with ``MetricCacheLoader``-style lzma+pickle, and the small
   candidate set is scored with ``pdm_score`` (one call per candidate) -> ``pdms_*`` arrays.

Output: ``<out>/<scene>.npz`` (see docs/pdm_closed.md §Fixtures). Usage:

    $REF/venv/bin/python dev/navsim_parity/make_pdm_closed_fixtures.py \\
        --navsim $REF/navsim --nuplan $REF/nuplan-devkit
"""

from __future__ import annotations

import argparse
import glob
import lzma
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)

import navsim_from_json as nfj  # noqa: E402


class _Lane:
    """Route lane / lane connector stand-in: id, polygon, no speed limit, parent roadblock."""

    def __init__(self, token, polygon, roadblock_id):
        self.id = token
        self.polygon = polygon
        self.speed_limit_mps = None
        self._rb = roadblock_id

    def get_roadblock_id(self):
        return self._rb


def build_planner():
    """PDMClosedPlanner exactly as MetricCacheProcessor.__init__ builds it."""
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.planning.simulation.planner.pdm_planner.pdm_closed_planner import PDMClosedPlanner
    from navsim.planning.simulation.planner.pdm_planner.proposal.batch_idm_policy import BatchIDMPolicy

    return PDMClosedPlanner(
        trajectory_sampling=TrajectorySampling(num_poses=50, interval_length=0.1),
        proposal_sampling=TrajectorySampling(num_poses=40, interval_length=0.1),
        idm_policies=BatchIDMPolicy(
            speed_limit_fraction=[0.2, 0.4, 0.6, 0.8, 1.0],
            fallback_target_velocity=15.0,
            min_gap_to_lead_agent=1.0,
            headway_time=1.5,
            accel_max=1.5,
            decel_max=3.0,
        ),
        lateral_offsets=[-1.0, 1.0],
        map_radius=100,
    )


def run_navsim_pdm_closed(scene):
    """NAVSIM's PDM-Closed on a JSON scene; returns (trajectory, details dict)."""
    from nuplan.common.actor_state.state_representation import StateSE2, TimePoint
    from nuplan.common.maps.maps_datatypes import TrafficLightStatusData, TrafficLightStatusType
    from nuplan.planning.simulation.history.simulation_history_buffer import SimulationHistoryBuffer
    from nuplan.planning.simulation.planner.abstract_planner import PlannerInput
    from nuplan.planning.simulation.simulation_time_controller.simulation_iteration import SimulationIteration
    from shapely.geometry import Polygon
    from navsim.planning.simulation.planner.pdm_planner.observation.pdm_occupancy_map import PDMDrivableMap

    vp = nfj.vehicle_parameters_from_json(scene)
    ego = nfj.build_ego_state(scene, vp)
    time_us = int(scene["ego"]["time_us"])
    detections = nfj._frame_to_detections(scene["tracked_objects"]["frames"][0], time_us)
    map_api = nfj._JsonMapApi(scene["map"]["polygons"])
    polys = {str(p["token"]): p for p in scene["map"]["polygons"]}

    planner = build_planner()
    planner._iteration = 0
    planner._map_api = map_api
    route_lane_dict = {}
    for lid in scene["route"]["lane_ids"]:
        p = polys.get(str(lid))
        if p is None:
            continue
        route_lane_dict[str(lid)] = _Lane(
            str(lid), Polygon(p["exterior"], holes=p.get("holes") or None), str(p.get("roadblock_id", ""))
        )
    planner._route_lane_dict = route_lane_dict
    planner._route_roadblock_dict = {rb: None for rb in scene["route"].get("roadblock_ids", [])}
    start_lane = _Lane("start", None, "")
    centerline = [StateSE2(float(x), float(y), float(h)) for x, y, h in scene["centerline"]]
    planner._get_starting_lane = lambda ego_state: start_lane
    planner._get_discrete_centerline = lambda current_lane, search_depth=30: list(centerline)
    planner._drivable_area_map = PDMDrivableMap.from_simulation(map_api, ego, planner._map_radius)

    reds = (scene.get("traffic_lights") or {}).get("red_lane_connector_ids") or [[]]
    lights = [TrafficLightStatusData(TrafficLightStatusType.RED, str(lc), time_us) for lc in (reds[0] if reds else [])]
    history = SimulationHistoryBuffer.initialize_from_list(buffer_size=1, ego_states=[ego], observations=[detections])
    planner_input = PlannerInput(
        iteration=SimulationIteration(index=0, time_point=TimePoint(time_us)),
        history=history,
        traffic_light_data=lights,
    )

    captured = {}
    orig = planner._scorer.score_proposals

    def capture(*args, **kwargs):
        out = orig(*args, **kwargs)
        captured["scores"] = np.array(out, dtype=np.float64)
        sc = planner._scorer
        captured["multi"] = np.array(sc._multi_metrics, dtype=np.float64)
        captured["weighted"] = np.array(sc._weighted_metrics, dtype=np.float64)
        captured["progress_raw"] = np.array(sc._progress_raw, dtype=np.float64)
        return out

    planner._scorer.score_proposals = capture
    trajectory = planner._get_closed_loop_trajectory(planner_input)
    best = int(np.argmax(captured["scores"]))
    states = trajectory.get_sampled_trajectory()
    rear = np.array([[s.rear_axle.x, s.rear_axle.y, s.rear_axle.heading] for s in states], dtype=np.float64)
    details = {
        "trajectory": rear,
        "state_array": np.array(planner._generator._state_array[best], dtype=np.float64),
        "proposal_se2": np.array(planner._generator._state_array[:, :41, :3], dtype=np.float64),
        "time_us": np.array([s.time_point.time_us for s in states], dtype=np.int64),
        "best": np.int64(best),
        "proposal_scores": captured["scores"],
        "proposal_multi": captured["multi"],
        "proposal_weighted": captured["weighted"],
        "proposal_progress_raw": captured["progress_raw"],
        "collided_track_ids": np.array(list(planner._observation.collided_track_ids), dtype=str),
        "route_lane_ids": np.array(list(planner._route_lane_dict.keys()), dtype=str),
    }
    return trajectory, details


def dump_and_score(scene, trajectory, candidates, interval, tmpdir):
    """MetricCache with NAVSIM's PDM-Closed trajectory, NAVSIM's dump(), lzma+pickle reload, pdm_score."""
    from navsim.planning.metric_caching.metric_cache import MetricCache
    import make_fixtures as mf

    vp = nfj.vehicle_parameters_from_json(scene)
    ego = nfj.build_ego_state(scene, vp)
    path = Path(tmpdir) / "log" / "unknown" / scene["name"] / "metric_cache.pkl"
    path.parent.mkdir(parents=True, exist_ok=True)
    MetricCache(
        file_path=path,
        trajectory=trajectory,
        ego_state=ego,
        observation=nfj.build_observation(scene),
        centerline=nfj.build_centerline(scene),
        route_lane_ids=[str(t) for t in scene["route"]["lane_ids"]],
        drivable_area_map=nfj.build_drivable_area_map(scene, ego),
    ).dump()
    with lzma.open(path, "rb") as fh:
        mc = pickle.load(fh)
    simulator, scorer = mf.build_scoring_objects()
    return mf.score_scene(mc, candidates, interval, simulator, scorer, label=scene["name"])


RED_LIGHT_VARIANTS = {"red_light_ahead": -20.0, "red_light_partial": -8.0, "red_light_within": 0.0}


def write_red_light_variants(out_dir: str) -> list:
    """Red-light scenes derived from ``intersection_crossing_ttc`` (numpy/json only, deterministic): the
    ego's own route connector ``lc_s_n`` is red at every step and the ego (with its reference) is moved
    along its heading by -20 m (connector ahead), -8 m (ego box partly on it) or 0 m (ego box within it,
    which PDM-Closed ignores)."""
    import json
    import math

    src = os.path.join(REPO, "tests/fixtures/scenes_json/intersection_crossing_ttc.json")
    with open(src) as fh:
        base = json.load(fh)
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, shift in RED_LIGHT_VARIANTS.items():
        d = json.loads(json.dumps(base))
        ra = d["ego"]["rear_axle"]
        dx, dy = shift * math.cos(ra["heading"]), shift * math.sin(ra["heading"])
        ra["x"] += dx
        ra["y"] += dy
        for row in d["reference_trajectory"]["states"]:
            row[0] += dx
            row[1] += dy
        reds = d["traffic_lights"]["red_lane_connector_ids"]
        d["traffic_lights"]["red_lane_connector_ids"] = [sorted(set(r) | {"lc_s_n"}) for r in reds]
        d["name"] = name
        d["description"] = (
            f"intersection_crossing_ttc with the ego's route connector lc_s_n red at every step, ego "
            f"moved {shift:+.0f} m along its heading (PDM-Closed red-light fixture)"
        )
        path = os.path.join(out_dir, name + ".json")
        with open(path, "w") as fh:
            json.dump(d, fh, separators=(",", ":"))
        paths.append(path)
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--navsim", required=True, help="folder containing navsim/ (NAVSIM v1.1 checkout)")
    ap.add_argument("--nuplan", required=True, help="folder containing nuplan/ (nuplan-devkit checkout)")
    ap.add_argument(
        "--scenes", nargs="*", default=None, help="JSON scenes (default: tests/fixtures/scenes_json/*.json)"
    )
    ap.add_argument("--candidates", default=os.path.join(REPO, "tests/fixtures/navsim/candidates_small.npy"))
    ap.add_argument("--interval", type=float, default=0.5)
    ap.add_argument("--out", default=os.path.join(REPO, "tests/fixtures/pdm_closed"))
    ap.add_argument(
        "--no-red-light-variants",
        action="store_true",
        help="do not (re)write and process tests/fixtures/pdm_closed/scenes/red_light_*.json",
    )
    a = ap.parse_args()
    nfj.setup_reference_paths(a.navsim, a.nuplan)
    import warnings

    warnings.filterwarnings("ignore")
    scenes = a.scenes or sorted(glob.glob(os.path.join(REPO, "tests/fixtures/scenes_json/*.json")))
    if not a.scenes and not a.no_red_light_variants:
        scenes += write_red_light_variants(os.path.join(a.out, "scenes"))
    candidates = np.load(a.candidates)
    os.makedirs(a.out, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for path in scenes:
            t0 = time.time()
            scene = nfj.load_scene(path)
            trajectory, det = run_navsim_pdm_closed(scene)
            scores = dump_and_score(scene, trajectory, candidates, a.interval, tmp)
            arrays = dict(det)
            for k in ("nc", "dac", "ddc", "ep", "ttc", "c", "score", "progress_raw", "valid"):
                arrays["pdms_" + k] = scores[k]
            for k in ("ref_nc", "ref_dac", "ref_ddc", "ref_ttc", "ref_c", "ref_progress_raw"):
                arrays["pdms_" + k] = scores[k]
            arrays["pdms_interval"] = np.float64(a.interval)
            arrays["candidates_sha256"] = np.array(
                nfj.hashlib.sha256(np.ascontiguousarray(candidates).tobytes()).hexdigest()
            )
            arrays["scene_sha256"] = np.array(nfj.file_sha256(path))
            arrays["scene_name"] = np.array(scene["name"])
            arrays["navsim_note"] = np.array(
                "NAVSIM v1.1 PDMClosedPlanner._get_closed_loop_trajectory with the JSON "
                "centerline (no lane graph), fallback speed limit; pdm_score per candidate "
                "on a MetricCache dumped by NAVSIM and reloaded with lzma+pickle"
            )
            out = os.path.join(a.out, scene["name"] + ".npz")
            tmp_out = out + ".tmp.npz"
            np.savez(tmp_out, **arrays)
            os.replace(tmp_out, out)
            print(
                f"{scene['name']}: best {det['best']}, end {det['trajectory'][-1, :2] - det['trajectory'][0, :2]}, "
                f"{time.time() - t0:.1f} s",
                flush=True,
            )


if __name__ == "__main__":
    main()
