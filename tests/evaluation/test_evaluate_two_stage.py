"""Two-stage (navhard) evaluation runner (evaluation/evaluate_two_stage.py) and its mapping file.

Frames are built from the reactive fixture scene ``straight_3lane_lead`` (lane graph, lead car): the original
frame (now), a copy 0.5 s earlier (previous), and synthetic copies 4.0 s / 3.5 s later, shifted along the ego
heading by about the 40 m the agent drives in 4 s (stage two). The per-frame scores are checked against direct
scorer calls, the aggregation against a hand computation of NAVSIM's formulas (weights, EC, combined score),
and the documented fall-back on a failure.
"""

import dataclasses
import json
import os
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from navsim_drivedpo.common.dataclasses import Trajectory, TrajectorySampling
from navsim_drivedpo.evaluation.evaluate_two_stage import (
    ONE_STAGE_SCORE,
    aggregate,
    evaluate_two_stage,
    frame_row,
    score_frames,
)
from navsim_drivedpo.evaluation.two_stage import pseudo_closed_loop_weights
from navsim_drivedpo.evaluation.two_stage_mapping import MappingFormatError, parse_mapping, read_mapping
from navsim_drivedpo.scenes.io import SceneRecord, save_scene
from navsim_drivedpo.scenes.lane_graph import lane_graph_from_json_dict
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2
from navsim_drivedpo.scoring.v2.comfort_v2 import two_frame_extended_comfort
from navsim_drivedpo.scoring.v2.reactive import score_candidates_v2_reactive

SCENE = os.path.join(
    os.path.dirname(__file__), "..", "fixtures", "navsim_v2_reactive", "scenes", "straight_3lane_lead.json"
)
SAMPLING = TrajectorySampling(num_poses=8, interval_length=0.5)


class CVAgent:
    """Constant velocity from the metric scene (privileged, so that JSON scenes without sensors work); speed
    factor per token to make the frames differ."""

    input_kind = "metric_scene"
    requires_scene = True

    def __init__(self, fail_on=()):
        self.fail_on = set(fail_on)

    def name(self):
        return "cv_test"

    def initialize(self):
        pass

    def get_sensor_config(self):
        return None

    def compute_trajectory(self, agent_input, metric):
        if metric.token in self.fail_on:
            raise RuntimeError("agent exploded")
        v = float(np.hypot(*metric.ego.velocity))
        t = np.arange(1, 9) * 0.5
        return Trajectory(np.stack([v * t, 0.02 * t**2, 0.004 * t], 1).astype(np.float32), SAMPLING)


def _shift(metric, token, dt_us, ahead_m=0.0, synthetic=False):
    """A copy of ``metric`` at time + dt_us, the ego (and its reference) moved ``ahead_m`` along its heading."""
    h = float(metric.ego.rear_axle[2])
    d = np.array([np.cos(h), np.sin(h)]) * ahead_m
    rear = metric.ego.rear_axle.copy()
    rear[:2] += d
    ref = metric.reference.copy()
    ref[:, :2] += d
    hist = metric.v2.ego_history.copy()
    hist[:, 0] += dt_us
    hist[:, 1:3] += d
    v2 = dataclasses.replace(
        metric.v2,
        ego_history=hist,
        human_trajectory=None if synthetic else metric.v2.human_trajectory,
        previous_states=None,
        previous_time_us=None,
        synthetic=synthetic,
    )
    ego = dataclasses.replace(metric.ego, time_us=int(metric.ego.time_us) + dt_us, rear_axle=rear)
    return dataclasses.replace(metric, token=token, ego=ego, reference=ref, v2=v2)


@pytest.fixture(scope="module")
def frames():
    base = load_scene_json(SCENE)
    with open(SCENE) as fh:
        graph = lane_graph_from_json_dict(json.load(fh))
    out = {
        "now": _shift(base, "now", 0),
        "prev": _shift(base, "prev", -500_000),
        "now2_a": _shift(base, "now2_a", 4_000_000, 40.2, True),
        "prev2_a": _shift(base, "prev2_a", 3_500_000, 40.2, True),
        "now2_b": _shift(base, "now2_b", 4_000_000, 39.7, True),
        "prev2_b": _shift(base, "prev2_b", 3_500_000, 39.7, True),
    }
    return out, graph


MAPPING = {("now", "prev"): [("now2_a", "prev2_a"), ("now2_b", "prev2_b")]}


def _loader(frames, graph, drop_graph=()):
    def load(token):
        return SimpleNamespace(metric=frames[token], scene=None, lane_graph=None if token in drop_graph else graph)

    return load


def test_frame_row_is_the_scorer_and_navsim_geometry(frames):
    fr, graph = frames
    m = fr["now2_a"]
    traj = CVAgent().compute_trajectory(None, m)
    row = frame_row(m, traj, "reactive", graph)
    direct = score_candidates_v2_reactive(m, np.asarray(traj.poses, np.float64)[None], 0.5, graph, return_states=True)
    assert row[ONE_STAGE_SCORE] == direct.score[0] and row["ego_progress"] == direct.ep[0]
    assert np.array_equal(row["ego_simulated_states"], direct.states[0]) and row["ego_simulated_states"].shape == (
        41,
        11,
    )
    assert row["frame_type"] == "synthetic" and row["start_time"] == m.ego.time_us * 1e-6
    h = m.ego.rear_axle[2]
    end = traj.poses[-1].astype(np.float64)
    exp = m.ego.rear_axle[:2] + [np.cos(h) * end[0] - np.sin(h) * end[1], np.sin(h) * end[0] + np.cos(h) * end[1]]
    assert abs(row["endpoint_x"] - exp[0]) < 1e-6 and abs(row["endpoint_y"] - exp[1]) < 1e-6
    assert row["weighted_metrics_array"].tolist() == [5.0, 5.0, 2.0, 2.0, 2.0]
    log = frame_row(m, traj, "non_reactive", None)
    assert log[ONE_STAGE_SCORE] == score_candidates_v2(m, np.asarray(traj.poses, np.float64)[None], 0.5).score[0]


def test_reactive_without_lane_graph_names_the_field(frames):
    fr, _ = frames
    with pytest.raises(ValueError, match="lane_graph"):
        frame_row(fr["now"], CVAgent().compute_trajectory(None, fr["now"]), "reactive", None)


def test_aggregation_matches_navsim_formulas(frames):
    fr, graph = frames
    rows, failures = score_frames(CVAgent(), _loader(fr, graph), MAPPING)
    assert not failures and rows["valid"].all()
    table, valid, reason = aggregate(rows, MAPPING)
    assert valid and reason is None
    r = rows.set_index("token")
    t = table.set_index("token")

    def ec(a, b):
        gap = round((r.loc[a, "start_time"] - r.loc[b, "start_time"]) / 0.1)
        return float(
            two_frame_extended_comfort(r.loc[a, "ego_simulated_states"][None], r.loc[b, "ego_simulated_states"], gap)[0]
        )

    def final(tok, ec_value):
        w = np.array([5, 5, 2, 2, 2.0])
        m = np.array(
            [
                r.loc[tok, c]
                for c in ("ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort")
            ]
            + [ec_value]
        )
        return r.loc[tok, "multiplicative_metrics_prod"] * (w * m).sum() / w.sum()

    ec1, ec_a, ec_b = ec("now", "prev"), ec("now2_a", "prev2_a"), ec("now2_b", "prev2_b")
    assert t.loc["now", "two_frame_extended_comfort_stage_one"] == ec1
    assert t.loc["prev2_b", "two_frame_extended_comfort_stage_two"] == ec_b
    s = {
        k: final(k, e)
        for k, e in (
            ("now", ec1),
            ("prev", ec1),
            ("now2_a", ec_a),
            ("prev2_a", ec_a),
            ("now2_b", ec_b),
            ("prev2_b", ec_b),
        )
    }
    for k, v in s.items():
        assert abs(t.loc[k, "score"] - v) < 1e-12, k
    w_now = pseudo_closed_loop_weights(
        (r.loc["now", "endpoint_x"], r.loc["now", "endpoint_y"]),
        np.array([[r.loc[k, "start_point_x"], r.loc[k, "start_point_y"]] for k in ("now2_a", "now2_b")]),
    )
    w_prev = pseudo_closed_loop_weights(
        (r.loc["prev", "endpoint_x"], r.loc["prev", "endpoint_y"]),
        np.array([[r.loc[k, "start_point_x"], r.loc[k, "start_point_y"]] for k in ("prev2_a", "prev2_b")]),
    )
    assert not np.allclose(w_now, 0.5)  # the perturbations are told apart by the weights
    stage2_now = w_now @ [s["now2_a"], s["now2_b"]]
    stage2_prev = w_prev @ [s["prev2_a"], s["prev2_b"]]
    combined = (s["now"] * stage2_now + s["prev"] * stage2_prev) / 2
    assert abs(t.loc["extended_pdm_score_combined", "score"] - combined) < 1e-12
    assert abs(t.loc["extended_pdm_score_stage_one", "score"] - (s["now"] + s["prev"]) / 2) < 1e-12
    assert abs(t.loc["extended_pdm_score_stage_two", "score"] - (stage2_now + stage2_prev) / 2) < 1e-12
    assert t.loc["extended_pdm_score_combined", "valid"] == True  # noqa: E712 (object column)
    assert list(table.columns[:2]) == ["token", "valid"] and table.columns[-1] == "score"
    assert "ego_progress_stage_one" in table.columns and "lane_keeping_stage_two" in table.columns
    assert np.isnan(t.loc["now2_a", "ego_progress_stage_one"]) and np.isnan(t.loc["now", "ego_progress_stage_two"])


def test_failed_token_falls_back_and_says_so(frames):
    fr, graph = frames
    rows, failures = score_frames(CVAgent(fail_on={"now2_b"}), _loader(fr, graph, drop_graph={"prev2_a"}), MAPPING)
    assert [f.token for f in failures] == ["prev2_a", "now2_b"]
    assert "lane_graph" in failures[0].error and "agent exploded" in failures[1].error
    table, valid, reason = aggregate(rows, MAPPING)
    assert not valid and "Invalid interval" in reason
    t = table.set_index("token")
    assert t.loc["extended_pdm_score_combined", "valid"] == False  # noqa: E712
    r = rows.set_index("token")
    assert t.loc["now", "score"] == r.loc["now", ONE_STAGE_SCORE]  # no EC: the one-stage EPDMS
    assert not bool(t.loc["now2_b", "valid"]) and np.isnan(t.loc["now2_b", "score"])
    assert np.isfinite(t.loc["extended_pdm_score_stage_one", "score"])


def test_scene_type_must_match_the_stage(frames):
    fr, graph = frames
    swapped = {("now", "prev"): [("now2_a", "now2_b"), ("prev2_a", "prev2_b")]}
    bad = dict(fr)
    bad["now2_a"] = _shift(fr["now"], "now2_a", 4_000_000)  # an original frame in stage two
    _, failures = score_frames(CVAgent(), _loader(bad, graph), swapped)
    assert [f.token for f in failures] == ["now2_a"] and "navsim_v2.scene_type" in failures[0].error


def test_mapping_file_navsim_yaml_and_errors(tmp_path):
    y = tmp_path / "navhard_two_stage.yaml"
    y.write_text(
        "defaults:\n- scene_filter: navhard_two_stage\ndata_split: test\nreactive_all_mapping:\n"
        "- - 'a1'\n  - 'a0'\n  - - - 'b1'\n      - 'b0'\n    - - 'c1'\n      - 'c0'\n"
    )
    assert read_mapping(str(y)) == {("a1", "a0"): [("b1", "b0"), ("c1", "c0")]}
    j = tmp_path / "m.json"
    j.write_text(json.dumps({"reactive_all_mapping": [["a1", "a0", [["b1"]]]]}))
    with pytest.raises(MappingFormatError, match=r"m.json: field 'reactive_all_mapping\[0\]\[2\]\[0\]'"):
        read_mapping(str(j))
    j.write_text(json.dumps({"mapping": []}))
    with pytest.raises(MappingFormatError, match="reactive_all_mapping"):
        read_mapping(str(j))
    with pytest.raises(MappingFormatError, match="same token"):
        parse_mapping([["a", "a", [["b", "c"]]]])
    with pytest.raises(MappingFormatError, match=r"\[0\]\[1\].*token"):
        parse_mapping([["a", None, [["b", "c"]]]])


def test_evaluate_two_stage_on_files(frames, tmp_path):
    fr, graph = frames
    d = tmp_path / "scenes"
    d.mkdir()
    for tok, m in fr.items():
        save_scene(str(d / f"{tok}.scene.npz"), SceneRecord(m))
    mp = tmp_path / "mapping.json"
    mp.write_text(json.dumps({"reactive_all_mapping": [["now", "prev", [list(p) for p in MAPPING[("now", "prev")]]]]}))
    out = tmp_path / "out"
    df = evaluate_two_stage(CVAgent(), str(d), str(mp), str(out), traffic="non_reactive", verbose=False)
    assert df.attrs["pseudo_closed_loop_valid"] and df.attrs["traffic"] == "non_reactive"
    csv = pd.read_csv(out / "pdm_scores.csv")
    assert csv["token"].tolist()[-3:] == [
        "extended_pdm_score_stage_one",
        "extended_pdm_score_stage_two",
        "extended_pdm_score_combined",
    ]
    assert "extended_pdm_score_combined" in (out / "summary.txt").read_text()
    mp.write_text(json.dumps({"reactive_all_mapping": [["now", "prev", [["now2_a", "missing_tok"]]]]}))
    with pytest.raises(ValueError, match="missing_tok"):
        evaluate_two_stage(CVAgent(), str(d), str(mp), str(tmp_path / "o2"), traffic="non_reactive", verbose=False)


def test_cli_two_stage(frames, tmp_path, capsys):
    from navsim_drivedpo.cli.main import main

    fr, _ = frames
    d = tmp_path / "scenes"
    d.mkdir()
    for tok, m in fr.items():
        save_scene(str(d / f"{tok}.scene.npz"), SceneRecord(m))
    mp = tmp_path / "two_stage.yaml"
    mp.write_text("reactive_all_mapping:\n- [now, prev, [[now2_a, prev2_a], [now2_b, prev2_b]]]\n")
    base = ["evaluate", "--agent", "human", "--scenes", str(d), "--two-stage", str(mp), "--quiet"]
    assert main(base + ["--traffic", "non_reactive", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "extended_pdm_score_combined" in out and "non_reactive traffic" in out
    # the scene files carry no lane graph: reactive traffic fails on every frame, named, exit status 0 unless asked
    assert main(base + ["--out", str(tmp_path / "r"), "--fail-on-invalid"]) == 1
    assert "lane_graph" in (tmp_path / "r" / "summary.txt").read_text()
    assert main(base + ["--metric-set", "v1.1", "--out", str(tmp_path / "x")]) == 2
    assert (
        main(
            ["evaluate", "--agent", "human", "--scenes", str(d), "--traffic", "reactive", "--out", str(tmp_path / "y")]
        )
        == 2
    )
