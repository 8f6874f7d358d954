#!/usr/bin/env python3
"""The two-stage CSV of the REAL NAVSIM v2.2 ``run_pdm_score.py`` on the frames of make_two_stage_scenes.py.

NAVSIM's own ``main`` and ``run_pdm_score`` (the per-token loop: agent, ``pdm_score`` with the REACTIVE IDM
traffic for both stages, the score row with frame type, start time, endpoint and start point, then
``create_scene_aggregators``, ``compute_final_scores``, ``calculate_individual_mapping_scores`` and the CSV with
the stage columns and the three summary rows) run unchanged. Only what reads NAVSIM's datasets is replaced, by
stand-ins given to the module's global names: ``SceneLoader`` / ``MetricCacheLoader`` (tokens and metric caches
from our JSON frames via ``../v2/navsim_v2_from_json.py``; an ``AgentInput`` is the token), ``instantiate`` (the
simulator / scorer / traffic policy as pdm_scorer.yaml and navsim_IDM_traffic_agents.yaml configure them, an agent
that returns ``trajectories.json``'s poses for the token, the scene filter), ``build_worker`` (nuPlan's
``Sequential``) and ``build_logger``. The IDM map is ``make_reactive_fixtures.LaneGraphMapApi`` of each frame's
lane graph (``map_name`` = the token).

    PY=$REF_V2/venv/bin/python
    $PY dev/navsim_parity/v2_reactive/make_two_stage_run_fixture.py --navsim $REF_V2/navsim \\
        --nuplan $REF_V2/nuplan-devkit --frames /tmp/two_stage_run

Writes ``<frames>/navsim_two_stage.csv`` (NAVSIM's file, renamed from its timestamp) and
``<frames>/navsim_rows.npz`` (per token: the score row's numbers before aggregation, the simulated states).
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import shutil
import sys
import tempfile
import time
from types import SimpleNamespace

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "v2"))
sys.path.insert(0, HERE)

import make_reactive_fixtures as mrf  # noqa: E402
import make_v2_fixtures as mv2  # noqa: E402
import navsim_v2_from_json as nv2  # noqa: E402


def run(frames_dir: str) -> None:
    import pandas as pd
    from nuplan.common.maps.maps_datatypes import SemanticMapLayer  # noqa: F401  (map stand-in imports)
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from nuplan.planning.utils.multithreading.worker_sequential import Sequential
    from omegaconf import OmegaConf

    import navsim.planning.script.run_pdm_score as rps
    import navsim.traffic_agents_policies.navsim_IDM_traffic_agents as idm_mod
    from navsim.common.dataclasses import Trajectory
    from navsim.planning.simulation.observation.navsim_idm_agents import NavsimIDMAgents

    with open(os.path.join(frames_dir, "trajectories.json")) as fh:
        trajectories = {k: np.asarray(v, dtype=np.float64) for k, v in json.load(fh).items()}
    import yaml

    with open(os.path.join(frames_dir, "mapping.yaml")) as fh:
        raw_mapping = yaml.safe_load(fh)["reactive_all_mapping"]
    paths = {os.path.basename(p)[:-5]: p for p in sorted(glob.glob(os.path.join(frames_dir, "scenes", "*.json")))}
    caches, apis, synthetic = {}, {}, set()
    for tok, p in paths.items():
        scene = nv2.load_scene(p)
        mc = nv2.build_metric_cache_v2(p)
        caches[tok] = dataclasses.replace(mc, map_parameters=dataclasses.replace(mc.map_parameters, map_name=tok))
        apis[tok] = mrf.LaneGraphMapApi(scene)
        if nv2.is_synthetic(scene):
            synthetic.add(tok)
    idm_mod.get_maps_api = lambda root, version, name: apis[name]
    stage_one = sorted(set(paths) - synthetic)
    stage_two = sorted(synthetic)
    sampling, simulator, scorer, _ = mv2.build_objects(True)
    cand_sampling = TrajectorySampling(time_horizon=4, interval_length=0.5)
    captured_rows = {}

    class Agent:
        requires_scene = False

        def initialize(self):
            pass

        def get_sensor_config(self):
            return None

        def compute_trajectory(self, agent_input):
            return Trajectory(poses=trajectories[agent_input], trajectory_sampling=cand_sampling)

    class SceneLoaderStub:
        def __init__(self, **kwargs):
            self.tokens = stage_one
            self.tokens_stage_one = stage_one
            self.reactive_tokens_stage_two = stage_two

        def get_tokens_list_per_log(self):
            return {"two_stage_log": stage_one + stage_two}

        def get_agent_input_from_token(self, token):
            return token

    class MetricCacheLoaderStub:
        def __init__(self, path):
            self.tokens = list(paths)

        def get_from_token(self, token):
            return caches[token]

    def instantiate(node, *args, **kwargs):
        kind = node.get("kind") if hasattr(node, "get") else getattr(node, "kind", None)
        if kind == "simulator":
            return simulator
        if kind == "scorer":
            return scorer
        if kind == "agent":
            return Agent()
        if kind == "filter":
            return SimpleNamespace(log_names=None, tokens=None)
        if kind == "policy":
            return idm_mod.NavsimIDMTrafficAgents(args[0], NavsimIDMAgents(**mrf.IDM_CONFIG))
        if kind == "sampling":
            return sampling
        raise KeyError(f"instantiate: unexpected node {node}")

    orig_pdm_score = rps.pdm_score

    def pdm_score_capture(metric_cache, **kw):
        row, states = orig_pdm_score(metric_cache=metric_cache, **kw)
        captured_rows[metric_cache.map_parameters.map_name] = (row.copy(), np.asarray(states))
        return row, states

    rps.SceneLoader = SceneLoaderStub
    rps.MetricCacheLoader = MetricCacheLoaderStub
    rps.instantiate = instantiate
    rps.build_worker = lambda cfg: Sequential()
    rps.build_logger = lambda cfg: None
    rps.pdm_score = pdm_score_capture
    out_dir = tempfile.mkdtemp(prefix="navsim_two_stage_")
    cfg = OmegaConf.create(
        {
            "navsim_log_path": frames_dir,
            "synthetic_scenes_path": frames_dir,
            "original_sensor_path": frames_dir,
            "synthetic_sensor_path": frames_dir,
            "metric_cache_path": frames_dir,
            "output_dir": out_dir,
            "verbose": False,
            "simulator": {"kind": "simulator", "proposal_sampling": {"kind": "sampling"}},
            "scorer": {"kind": "scorer"},
            "agent": {"kind": "agent"},
            "traffic_agents_policy": {"reactive": {"kind": "policy"}, "non_reactive": {"kind": "unused"}},
            "train_test_split": {"scene_filter": {"kind": "filter"}, "reactive_all_mapping": raw_mapping},
        }
    )
    t0 = time.time()
    rps.main.__wrapped__(cfg)
    elapsed = time.time() - t0
    csvs = sorted(glob.glob(os.path.join(out_dir, "*.csv")))
    assert len(csvs) == 1, csvs
    shutil.copyfile(csvs[0], os.path.join(frames_dir, "navsim_two_stage.csv"))
    shutil.rmtree(out_dir)
    cols = list(mv2.METRICS.values())
    tokens = sorted(captured_rows)
    arrays = {
        "tokens": np.array(tokens),
        "metric_columns": np.array(cols),
        "metrics": np.array([[float(captured_rows[t][0][c].iloc[0]) for c in cols] for t in tokens]),
        "states": np.stack([captured_rows[t][1] for t in tokens]),
        "elapsed_s": np.float64(elapsed),
    }
    np.savez_compressed(os.path.join(frames_dir, "navsim_rows.npz"), **arrays)
    df = pd.read_csv(os.path.join(frames_dir, "navsim_two_stage.csv"))
    print(df.iloc[-3:][["token", "valid", "score"]].to_string())
    print(f"{len(tokens)} frames scored by NAVSIM in {elapsed:.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--navsim", required=True)
    ap.add_argument("--nuplan", required=True)
    ap.add_argument("--frames", required=True, help="the output folder of make_two_stage_scenes.py")
    a = ap.parse_args()
    nv2.setup_reference_paths(a.navsim, a.nuplan)
    import warnings

    warnings.filterwarnings("ignore")
    run(a.frames)


if __name__ == "__main__":
    main()
