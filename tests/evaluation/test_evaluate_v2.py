"""drivedpo evaluate --metric-set v2: our EPDMS scorer and NAVSIM v2's one-stage CSV columns."""

import argparse
import math

import numpy as np
import pandas as pd
import pytest

from navsim_drivedpo.cli import evaluate as ecli
from navsim_drivedpo.evaluation import ConstantVelocityAgent, HumanAgent, evaluate_agent, read_scores_csv
from navsim_drivedpo.evaluation.evaluate import METRIC_COLUMNS_V2, NAVSIM_COLUMNS_V2, score_trajectory
from navsim_drivedpo.scenes.io import load_scene
from navsim_drivedpo.scoring.v2 import score_candidates_v2


def test_v2_columns_are_navsim_v2_one_stage():
    assert NAVSIM_COLUMNS_V2 == [
        "token",
        "valid",
        "no_at_fault_collisions",
        "drivable_area_compliance",
        "driving_direction_compliance",
        "traffic_light_compliance",
        "ego_progress",
        "time_to_collision_within_bound",
        "lane_keeping",
        "history_comfort",
        "two_frame_extended_comfort",
        "score",
    ]


@pytest.mark.parametrize("agent_cls", [ConstantVelocityAgent, HumanAgent])
def test_v2_table_and_average(eval_suite, tmp_path, agent_cls, capsys):
    d, entries = eval_suite
    df = evaluate_agent(agent_cls(), d, str(tmp_path), metric_set="v2")
    csv = pd.read_csv(tmp_path / "pdm_scores.csv", index_col=0)
    assert list(csv.columns) == NAVSIM_COLUMNS_V2 + ["family"]
    assert csv["token"].iloc[-1] == "average_all_frames" and len(csv) == len(entries) + 1
    rows = csv.iloc[:-1]
    assert rows["valid"].all()
    # no previous frame in these scenes: EC is NaN (left out of the score and of the average, as NAVSIM does)
    assert rows["two_frame_extended_comfort"].isna().all()
    for c in METRIC_COLUMNS_V2:
        if c != "two_frame_extended_comfort":
            assert csv[c].iloc[-1] == pytest.approx(rows[c].mean())
    one = rows.iloc[0]
    mult = one[["no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance"]].prod()
    mult *= one["traffic_light_compliance"]
    weighted = (
        5 * one["ego_progress"]
        + 5 * one["time_to_collision_within_bound"]
        + 2 * one["lane_keeping"]
        + 2 * one["history_comfort"]
    ) / 14
    assert one["score"] == pytest.approx(mult * weighted, abs=1e-12)
    back = read_scores_csv(str(tmp_path / "pdm_scores.csv"))
    assert back.attrs["metric_set"] == "v2"
    out = capsys.readouterr().out
    assert "EPDMS" in out and "TLC" in out and "valid: 6 / 6" in out
    assert df.attrs["metric_set"] == "v2"


def test_v2_row_equals_the_scorer(eval_suite):
    d, entries = eval_suite
    rec = load_scene(f"{d}/{entries[0]['file']}")
    traj = ConstantVelocityAgent().compute_trajectory(rec.scene.get_agent_input())
    row = score_trajectory(rec.metric, traj, "v2")
    s = score_candidates_v2(rec.metric, np.asarray(traj.poses)[None], 0.5)
    assert row["lane_keeping"] == s.lk[0] and row["score"] == s.score[0]
    assert math.isnan(row["two_frame_extended_comfort"])


def test_cli_metric_set(eval_suite, tmp_path):
    d, _ = eval_suite
    p = argparse.ArgumentParser()
    ecli.register(p.add_subparsers())
    a = p.parse_args(
        ["evaluate", "--agent", "constant_velocity", "--scenes", d, "--out", str(tmp_path), "--metric-set", "v2"]
    )
    assert a.func(a) == 0
    assert "lane_keeping" in pd.read_csv(tmp_path / "pdm_scores.csv").columns
