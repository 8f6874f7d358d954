import argparse
import json
import math
import os

import numpy as np
import pandas as pd
import pytest

from navsim_drivedpo.evaluation import (
    COLUMNS,
    METRIC_COLUMNS,
    NAVSIM_COLUMNS,
    AgentUnavailable,
    ConstantVelocityAgent,
    HumanAgent,
    evaluate_agent,
    load_agent,
    read_scores_csv,
)
from navsim_drivedpo.cli import evaluate as ecli


def _read(path):
    return pd.read_csv(path, index_col=0)


def test_navsim_column_order():
    assert NAVSIM_COLUMNS == [
        "token",
        "valid",
        "no_at_fault_collisions",
        "drivable_area_compliance",
        "ego_progress",
        "time_to_collision_within_bound",
        "comfort",
        "driving_direction_compliance",
        "score",
    ]
    assert COLUMNS == NAVSIM_COLUMNS + ["family"]


@pytest.mark.parametrize("agent_cls", [ConstantVelocityAgent, HumanAgent])
@pytest.mark.slow
def test_baseline_csv_and_average(eval_suite, tmp_path, agent_cls, capsys):
    d, entries = eval_suite
    df = evaluate_agent(agent_cls(), d, str(tmp_path))
    csv = _read(tmp_path / "pdm_scores.csv")
    assert list(csv.columns) == COLUMNS
    assert len(csv) == len(entries) + 1 and csv["token"].iloc[-1] == "average"
    rows = csv.iloc[:-1]
    assert set(rows["token"]) == {e["token"] for e in entries}
    assert rows["valid"].all() and bool(csv["valid"].iloc[-1])
    assert dict(zip(rows["token"], rows["family"])) == {e["token"]: e["family"] for e in entries}
    for c in METRIC_COLUMNS:
        assert csv[c].iloc[-1] == pytest.approx(rows.loc[rows["valid"], c].mean())
        assert rows[c].between(0, 1).all()
    assert df["score"].iloc[-1] == pytest.approx(csv["score"].iloc[-1])
    assert json.loads((tmp_path / "failures.json").read_text()) == []
    out = capsys.readouterr().out
    assert "PDMS" in out and "valid: 6 / 6" in out and "intersection" in out


def test_constant_velocity_poses():
    from navsim_drivedpo.common.dataclasses import EgoStatus

    st = EgoStatus(
        ego_pose=np.zeros(3),
        ego_velocity=np.array([3.0, 4.0], np.float32),
        ego_acceleration=np.zeros(2, np.float32),
        driving_command=np.array([0, 1, 0, 0]),
    )

    class AI:
        ego_statuses = [st]

    t = ConstantVelocityAgent().compute_trajectory(AI())
    assert t.poses.shape == (8, 3) and t.poses.dtype == np.float32
    np.testing.assert_allclose(t.poses[:, 0], 5.0 * 0.5 * np.arange(1, 9))
    assert np.all(t.poses[:, 1:] == 0)
    assert t.trajectory_sampling.interval_length == 0.5


class _FailsOn:
    """Constant velocity, but raises on one token (privileged only to know which scene it is on)."""

    requires_scene = True

    def __init__(self, bad_token):
        self.bad, self.inner, self.initialized = bad_token, ConstantVelocityAgent(), False

    def name(self):
        return "FailsOn"

    def initialize(self):
        self.initialized = True

    def compute_trajectory(self, agent_input, scene):
        if scene.scene_metadata.initial_token == self.bad:
            raise RuntimeError("boom on purpose")
        return self.inner.compute_trajectory(agent_input)


def test_failing_token_excluded_and_listed(eval_suite, tmp_path, capsys):
    d, entries = eval_suite
    bad = entries[2]["token"]
    agent = _FailsOn(bad)
    df = evaluate_agent(agent, d, str(tmp_path))
    assert agent.initialized
    csv = _read(tmp_path / "pdm_scores.csv")
    row = csv[csv["token"] == bad].iloc[0]
    assert not row["valid"] and all(math.isnan(row[c]) for c in METRIC_COLUMNS)
    assert row["family"] == entries[2]["family"]
    good = csv[(csv["token"] != "average") & csv["valid"]]
    assert len(good) == 5
    avg = csv.iloc[-1]
    assert avg["token"] == "average" and not avg["valid"]
    for c in METRIC_COLUMNS:
        assert avg[c] == pytest.approx(good[c].mean())
    fails = json.loads((tmp_path / "failures.json").read_text())
    assert (
        [f["token"] for f in fails] == [bad]
        and "boom on purpose" in fails[0]["error"]
        and "Traceback" in fails[0]["traceback"]
    )
    assert df.attrs["failures"][0]["token"] == bad
    out = capsys.readouterr().out
    assert "FAILED tokens (1" in out and bad in out and "valid: 5 / 6" in out
    assert read_scores_csv(str(tmp_path / "pdm_scores.csv"))["valid"].dtype == bool


def test_split_and_unreadable_file(eval_suite, tmp_path):
    d, entries = eval_suite
    df = evaluate_agent(ConstantVelocityAgent(), d, str(tmp_path / "val"), split="val", verbose=False)
    assert set(df["token"][:-1]) == {e["token"] for e in entries if e["split"] == "val"}
    with pytest.raises(ValueError, match="no scene files"):
        evaluate_agent(ConstantVelocityAgent(), d, str(tmp_path / "x"), split="nope", verbose=False)
    # a corrupt file is a failed row, not a crash
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "deadbeef.scene.npz").write_bytes(b"not a zip")
    df = evaluate_agent(
        ConstantVelocityAgent(), [str(broken / "deadbeef.scene.npz")], str(tmp_path / "b"), verbose=False
    )
    assert df["token"].tolist() == ["deadbeef", "average"] and not df["valid"].any()
    assert math.isnan(df["score"].iloc[-1])


def test_load_agent_builtins(tmp_path):
    assert isinstance(load_agent("constant_velocity"), ConstantVelocityAgent)
    assert load_agent("human").requires_scene
    with pytest.raises(ValueError, match="no checkpoint"):
        load_agent("human", checkpoint="x.pt")
    with pytest.raises(FileNotFoundError, match="builtin"):
        load_agent(str(tmp_path / "nope.yaml"))
    try:
        import navsim_drivedpo.agent.pdm_closed_agent  # noqa: F401
    except ImportError:
        with pytest.raises(AgentUnavailable, match="PDMClosedAgent"):
            load_agent("pdm_closed")


def test_cli_evaluate_several_agents_skips_missing(eval_suite, tmp_path, capsys):
    d, _ = eval_suite
    p = argparse.ArgumentParser()
    ecli.register(p.add_subparsers())
    a = p.parse_args(
        [
            "evaluate",
            "--agent",
            "constant_velocity",
            "pdm_closed",
            "--scenes",
            d,
            "--out",
            str(tmp_path),
            "--split",
            "val",
            "--quiet",
        ]
    )
    assert a.func(a) == 0
    assert (tmp_path / "constant_velocity" / "pdm_scores.csv").exists()
    try:
        import navsim_drivedpo.agent.pdm_closed_agent  # noqa: F401
    except ImportError:
        assert "skipping pdm_closed" in capsys.readouterr().err
    else:
        csv = _read(tmp_path / "pdm_closed" / "pdm_scores.csv")
        assert csv["valid"].all() and len(csv) == 4


@pytest.mark.slow
def test_cli_evaluate_yaml_agent(eval_suite, tmp_path):
    d, entries = eval_suite
    cfg = os.path.join(os.path.dirname(__file__), "..", "..", "agent_configs", "drivedpo_agent_light.yaml")
    if not os.path.exists(cfg):
        pytest.skip("agent_configs/drivedpo_agent_light.yaml missing")
    pytest.importorskip("navsim_drivedpo.agent")
    p = argparse.ArgumentParser()
    ecli.register(p.add_subparsers())
    one = [e for e in entries if e["split"] == "val"][0]
    a = p.parse_args(["evaluate", "--agent", cfg, "--scenes", d, "--out", str(tmp_path), "--split", "val", "--quiet"])
    assert a.func(a) == 0
    csv = _read(tmp_path / "pdm_scores.csv")
    assert csv["valid"].all() and one["token"] in set(csv["token"])
