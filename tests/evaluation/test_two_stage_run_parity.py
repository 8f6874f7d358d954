"""``drivedpo evaluate --two-stage`` end to end against the REAL NAVSIM v2.2 ``run_pdm_score.py``.

dev/navsim_parity/v2_reactive/make_two_stage_scenes.py builds 32 frames from 4 reactive fixture scenes (per
base: now, previous, 3 synthetic pairs 4 s later around the endpoint of now's trajectory) with the trajectory the
"agent" submits on each; make_two_stage_run_fixture.py ran NAVSIM's own ``main`` / ``run_pdm_score`` on them with
the reactive IDM traffic for both stages (only dataset readers stubbed) and left its CSV,
tests/fixtures/navsim_v2_reactive/two_stage_run/navsim_two_stage.csv. Here the frames are regenerated (their
sha256 must be those NAVSIM scored), imported as scene files with their lane graphs, evaluated by
``evaluate_two_stage`` with an agent that submits the same poses, and the two CSVs compared cell by cell."""

import importlib.util
import json
import os

import numpy as np
import pandas as pd
import pytest

from navsim_drivedpo.common.dataclasses import Trajectory, TrajectorySampling
from navsim_drivedpo.evaluation.evaluate_two_stage import evaluate_two_stage
from navsim_drivedpo.scenes.io import SceneRecord, save_scene
from navsim_drivedpo.scenes.lane_graph import lane_graph_from_json_dict
from navsim_drivedpo.scenes.scene_json import load_scene_json

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
FIX = os.path.join(ROOT, "tests", "fixtures", "navsim_v2_reactive", "two_stage_run")
TOOL = os.path.join(ROOT, "dev", "navsim_parity", "v2_reactive", "make_two_stage_scenes.py")
DISCRETE = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance")
DISCRETE += ("traffic_light_compliance", "time_to_collision_within_bound", "lane_keeping", "history_comfort")
DISCRETE += ("two_frame_extended_comfort",)


class ReplayAgent:
    input_kind = "metric_scene"
    requires_scene = True

    def __init__(self, poses):
        self.poses = poses

    def name(self):
        return "replay"

    def initialize(self):
        pass

    def get_sensor_config(self):
        return None

    def compute_trajectory(self, agent_input, metric):
        return Trajectory(self.poses[metric.token], TrajectorySampling(num_poses=8, interval_length=0.5))


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    spec = importlib.util.spec_from_file_location("make_two_stage_scenes", TOOL)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    gen = str(tmp_path_factory.mktemp("frames"))
    tool.make(gen)
    with open(os.path.join(gen, "frames_sha256.json")) as a, open(os.path.join(FIX, "frames_sha256.json")) as b:
        assert json.load(a) == json.load(b), "the frames changed since NAVSIM scored them: rerun the tools"
    scenes = str(tmp_path_factory.mktemp("scenes"))
    for name in sorted(os.listdir(os.path.join(gen, "scenes"))):
        path = os.path.join(gen, "scenes", name)
        with open(path) as fh:
            graph = lane_graph_from_json_dict(json.load(fh))
        m = load_scene_json(path)
        save_scene(os.path.join(scenes, m.token + ".scene.npz"), SceneRecord(m, None, lane_graph=graph))
    with open(os.path.join(FIX, "trajectories.json")) as fh:
        poses = {k: np.asarray(v, dtype=np.float64) for k, v in json.load(fh).items()}
    out = str(tmp_path_factory.mktemp("out"))
    ours = evaluate_two_stage(ReplayAgent(poses), scenes, os.path.join(FIX, "mapping.yaml"), out, verbose=False)
    navsim = pd.read_csv(os.path.join(FIX, "navsim_two_stage.csv"), index_col=0)
    return ours, navsim, out


@pytest.mark.slow
def test_same_rows_and_columns(tables):
    ours, navsim, out = tables
    assert list(ours.columns) == list(navsim.columns) + ["family"]
    assert sorted(ours["token"]) == sorted(navsim["token"]) and len(navsim) == 35
    assert ours.attrs["pseudo_closed_loop_valid"] and navsim["valid"].all()
    written = pd.read_csv(os.path.join(out, "pdm_scores.csv"), index_col=0)
    assert list(written.columns) == list(ours.columns)


@pytest.mark.slow
def test_every_cell_equals_navsim(tables):
    ours, navsim, _ = tables
    a = navsim.set_index("token")
    b = ours.set_index("token").loc[a.index]
    zero_seen = set()
    for col in a.columns:
        if col == "valid":
            continue
        x, y = a[col].to_numpy(float), b[col].to_numpy(float)
        assert np.array_equal(np.isnan(x), np.isnan(y)), col
        ok = ~np.isnan(x)
        is_token = ~a.index.str.startswith("extended_pdm_score")
        if col.rsplit("_stage_", 1)[0] in DISCRETE:
            assert np.array_equal(x[ok & is_token], y[ok & is_token]), col  # every per-frame discrete value
            if np.any(x[ok & is_token] == 0.0):
                zero_seen.add(col.rsplit("_stage_", 1)[0])
        np.testing.assert_allclose(y[ok], x[ok], rtol=0, atol=1e-12, err_msg=col)
    # the fixture is not all ones: these metrics are 0 on some frame
    assert {"no_at_fault_collisions", "time_to_collision_within_bound", "lane_keeping", "history_comfort"} <= zero_seen
    assert "two_frame_extended_comfort" in zero_seen
    combined = a.loc["extended_pdm_score_combined", "score"]
    assert 0.2 < combined < 0.8 and abs(b.loc["extended_pdm_score_combined", "score"] - combined) <= 1e-12
