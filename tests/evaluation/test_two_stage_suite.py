"""The two-stage paths on a generated two-stage suite (``scenes generate --two-stage``): the one-stage selection
leaves the extra frames out, ``evaluate --two-stage`` scores every frame of the mapping with reactive traffic, and
``submit --format v2 --two-stage`` writes NAVSIM v2's two stages (first: now + previous frames, second: the
synthetic frames) and checks them."""

import os

import pandas as pd
import pytest

from navsim_drivedpo.cli.main import main
from navsim_drivedpo.evaluation.common import select_scenes
from navsim_drivedpo.evaluation.submission import load_submission, two_stage_tokens
from navsim_drivedpo.evaluation.two_stage_mapping import read_mapping
from navsim_drivedpo.synthetic.generator import generate_suite

META = ["--team-name", "t", "--authors", "a", "--email", "e@x", "--institution", "i", "--country", "c"]


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("two_stage_suite"))
    generate_suite(d, 2, seed=3, families=["lead_braking", "intersection"], progress=False, two_stage=2)
    return d, os.path.join(d, "two_stage_mapping.yaml")


@pytest.mark.slow
def test_one_stage_selection_leaves_the_extra_frames_out(suite):
    d, mp = suite
    plain = select_scenes(d)
    every = select_scenes(d, include_two_stage=True)
    assert len(plain) == 2 and len(every) == 2 * (2 + 2 * 2)
    assert {e.split for e in every} - {e.split for e in plain} == {"two_stage"}
    assert len(select_scenes(d, "two_stage")) == 2 * (1 + 2 * 2)


@pytest.mark.slow
def test_evaluate_two_stage_on_the_suite(suite, tmp_path, capsys):
    d, mp = suite
    out = tmp_path / "eval"
    assert (
        main(
            ["evaluate", "--agent", "constant_velocity", "--scenes", d, "--two-stage", mp, "--quiet", "--out", str(out)]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "2 pairs, 4 stage-one + 8 stage-two frames, reactive traffic" in text
    df = pd.read_csv(out / "pdm_scores.csv", index_col=0)
    assert len(df) == 12 + 3 and df["valid"].all()
    assert df["family"].fillna("").str.len().gt(0).sum() == 12  # every frame knows its family, summaries none


def test_submit_two_stage_and_check(suite, tmp_path, capsys):
    d, mp = suite
    out = str(tmp_path / "sub.pkl")
    base = ["submit", "--agent", "constant_velocity", "--scenes", d, "--format", "v2", "--two-stage", mp, "--quiet"]
    assert main(base + ["--out", out] + META) == 0
    sub = load_submission(out)
    one, two, _ = two_stage_tokens(d, mp)
    assert sorted(sub["first_stage_predictions"][0]) == sorted(one) and len(one) == 4
    assert sorted(sub["second_stage_predictions"][0]) == sorted(two) and len(two) == 8
    mapping = read_mapping(mp)
    assert set(one) == {t for pair in mapping for t in pair}
    capsys.readouterr()
    assert main(["submit", "--check", out, "--scenes", d, "--two-stage", mp]) == 0
    checked = capsys.readouterr().out
    assert "OK: 4 predicted tokens + 8 second-stage" in checked
    assert "not in the split" not in checked and "second-stage completeness not checked" not in checked
    # without the mapping the previous frames are outside the scenes' own set: named, as NAVSIM would ignore them
    assert main(["submit", "--check", out, "--scenes", d]) == 0
    assert "2 predicted tokens are not in the split" in capsys.readouterr().out
