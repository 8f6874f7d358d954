"""NAVSIM v2 submission pickles: first_stage_predictions + second_stage_predictions, created and checked."""

import argparse
import pickle

import numpy as np
import pytest

from navsim_drivedpo.cli import submit as ecli
from navsim_drivedpo.common.dataclasses import Trajectory, TrajectorySampling
from navsim_drivedpo.evaluation import ConstantVelocityAgent, SubmissionError, create_submission, load_submission
from navsim_drivedpo.evaluation.submission import (
    SUBMISSION_KEYS_V2,
    build_submission,
    check_submission,
    submission_format,
)

META = dict(team_name="team", authors="a, b", email="a@b.c", institution="inst", country="DE")


def _traj():
    return Trajectory(np.zeros((8, 3)), TrajectorySampling(num_poses=8, interval_length=0.5))


def test_v2_keys_like_navsim_v2(eval_suite, tmp_path):
    d, entries = eval_suite
    out = str(tmp_path / "sub.pkl")
    report = create_submission(ConstantVelocityAgent(), d, out, split="val", navsim_format="v2", **META)
    assert report.ok and report.num_tokens == 3
    with open(out, "rb") as fh:
        sub = pickle.load(fh)  # our own file
    assert (
        list(sub)
        == list(SUBMISSION_KEYS_V2)
        == [
            "team_name",
            "authors",
            "email",
            "institution",
            "country / region",
            "first_stage_predictions",
            "second_stage_predictions",
        ]
    )
    assert submission_format(sub) == "v2"
    first, second = sub["first_stage_predictions"], sub["second_stage_predictions"]
    assert len(first) == 1 and len(second) == 1 and second[0] == {}  # no second stage: NAVSIM writes {}
    assert sorted(first[0]) == sorted(e["token"] for e in entries if e["split"] == "val")
    # a second stage from scene files (here: the same directory, the 'train' split's scenes stand in)
    out2 = str(tmp_path / "sub2.pkl")
    r2 = create_submission(
        ConstantVelocityAgent(), d, out2, split="val", navsim_format="v2", stage_two_scenes=d, **META
    )
    assert r2.ok and len(load_submission(out2)["second_stage_predictions"][0]) == len(entries)
    with pytest.raises(SubmissionError, match="NAVSIM v2 submission format"):
        create_submission(ConstantVelocityAgent(), d, str(tmp_path / "x.pkl"), split="val", stage_two_scenes=d, **META)


def test_v2_check_finds_problems():
    base = build_submission({"t1": _traj()}, "t", "a", "e", "i", "c", navsim_format="v2")
    assert check_submission(base, ["t1"]).ok
    r = check_submission(base, ["t1", "t2"])
    assert not r.ok and any("missing 1 of 2 split tokens" in p for p in r.problems)
    mixed = dict(base, predictions=[{"t1": _traj()}])
    r = check_submission(mixed, ["t1"])
    assert any("a mix of v1.1 'predictions' and v2 stage keys" in p for p in r.problems)
    no_second = {k: v for k, v in base.items() if k != "second_stage_predictions"}
    assert any("missing keys ['second_stage_predictions']" in p for p in check_submission(no_second).problems)
    bad_second = dict(base, second_stage_predictions={"t9": _traj()})
    assert any("second_stage_predictions' must be a list" in p for p in check_submission(bad_second).problems)
    nan = _traj()
    nan.poses[3, 1] = np.nan
    two = build_submission({"t1": _traj()}, "t", "a", "e", "i", "c", "v2", second_stage={"s1": nan})
    r = check_submission(two, ["t1"], ["s1", "s2"])
    assert any("second_stage_predictions[0]: s1: non-finite pose value" in p for p in r.problems)
    assert any("second_stage_predictions[0]: missing 1 of 2 split tokens" in p for p in r.problems)
    with pytest.raises(ValueError, match="no second stage"):
        build_submission({}, "t", "a", "e", "i", "c", "v1.1", second_stage={"s": _traj()})


def test_v2_cli_round_trip(eval_suite, tmp_path, capsys):
    d, entries = eval_suite
    p = argparse.ArgumentParser()
    ecli.register(p.add_subparsers())
    out = str(tmp_path / "v2.pkl")
    args = ["submit", "--agent", "constant_velocity", "--scenes", d, "--split", "val", "--out", out, "--quiet"]
    args += ["--team-name", "t", "--authors", "a", "--email", "e", "--institution", "i", "--country", "c"]
    a = p.parse_args(args + ["--format", "v2", "--stage-two-scenes", d])
    assert a.func(a) == 0
    tok = tmp_path / "stage2.txt"
    tok.write_text("\n".join(e["token"] for e in entries) + "\nmissing_token\n")
    a = p.parse_args(["submit", "--check", out, "--scenes", d, "--split", "val", "--stage-two-tokens", str(tok)])
    assert a.func(a) == 1
    assert "second_stage_predictions[0]: missing 1 of" in capsys.readouterr().out
