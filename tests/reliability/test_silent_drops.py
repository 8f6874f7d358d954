"""Nothing is dropped silently (issue 23, item 4): two-stage pairs left out by ``--split`` are named (count and
first tokens) on stderr and in the summary, ``--strict`` makes them an error."""

from __future__ import annotations

import os

import pytest
import yaml

from navsim_drivedpo.cli.main import main
from navsim_drivedpo.evaluation.common import select_scenes
from navsim_drivedpo.evaluation.two_stage_mapping import read_mapping, resolve_frames
from navsim_drivedpo.synthetic.generator import generate_suite

META = ["--team-name", "t", "--authors", "a", "--email", "e@x", "--institution", "i", "--country", "c"]


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    """A generated two-stage suite (2 pairs) and a mapping with a third pair whose frames are in no split."""
    d = str(tmp_path_factory.mktemp("drops"))
    generate_suite(d, 2, seed=3, families=["lead_braking", "intersection"], progress=False, two_stage=2)
    mapping = read_mapping(os.path.join(d, "two_stage_mapping.yaml"))
    splits = {e.split for e in select_scenes(d)}
    assert len(splits) == 1
    raw = [[now, prev, [list(p) for p in pairs]] for (now, prev), pairs in mapping.items()]
    raw.append(["ghost_now", "ghost_prev", [["ghost_now2", "ghost_prev2"]]])
    mp = os.path.join(d, "with_ghost.yaml")
    with open(mp, "w") as fh:
        yaml.safe_dump({"reactive_all_mapping": raw}, fh)
    return d, mp, splits.pop()


@pytest.mark.slow
def test_resolve_frames_names_the_left_out_pairs(suite, capsys):
    d, mp, split = suite
    mapping, stage, _ = resolve_frames(d, mp, split)
    assert len(mapping) == 2 and mapping.left_out == [("ghost_now", "ghost_prev")]
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "1 pair(s) of" in err and "ghost_now" in err and "--strict" in err
    with pytest.raises(ValueError, match=r"--strict.*1 pair\(s\).*ghost_now"):
        resolve_frames(d, mp, split, strict=True)
    mapping, _, _ = resolve_frames(d, os.path.join(d, "two_stage_mapping.yaml"), split)
    assert mapping.left_out == [] and capsys.readouterr().err == ""


def test_evaluate_names_left_out_pairs_in_stderr_and_summary_and_strict_refuses(suite, tmp_path, capsys):
    d, mp, split = suite
    base = ["evaluate", "--agent", "constant_velocity", "--scenes", d, "--two-stage", mp, "--split", split, "--quiet"]
    assert main(base + ["--traffic", "non_reactive", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "1 pair(s) of" in err and "ghost_now" in err
    summary = (tmp_path / "o" / "summary.txt").read_text()
    assert "left out: 1 pair(s)" in summary and "ghost_now" in summary
    assert main(base + ["--strict", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("drivedpo: error: ") and err.count("\n") == 1 and "ghost_now" in err
    assert not (tmp_path / "s" / "pdm_scores.csv").exists()


def test_submit_names_left_out_pairs_and_strict_refuses(suite, tmp_path, capsys):
    d, mp, split = suite
    base = ["submit", "--agent", "constant_velocity", "--scenes", d, "--format", "v2", "--two-stage", mp]
    base += ["--split", split, "--quiet"] + META
    assert main(base + ["--out", str(tmp_path / "sub.pkl")]) == 0
    assert "ghost_now" in capsys.readouterr().err
    assert main(base + ["--strict", "--out", str(tmp_path / "strict.pkl")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("drivedpo: error: ") and "ghost_now" in err and not (tmp_path / "strict.pkl").exists()
    assert (
        main(["submit", "--check", str(tmp_path / "sub.pkl"), "--scenes", d, "--two-stage", mp, "--split", split]) == 0
    )
    assert "ghost_now" in capsys.readouterr().err


def test_epdms_without_ego_history_warns_once_and_the_summary_records_it(tmp_path, capsys):
    """A scene without a navsim_v2 block scores HC on the candidate alone: one warning per run, noted in the
    summary with the tokens (was: silent)."""
    import dataclasses

    from navsim_drivedpo.scenes.io import SceneRecord, list_scene_files, load_scene, save_scene

    src = str(tmp_path / "src")
    generate_suite(src, 3, seed=3, progress=False)
    d = tmp_path / "scenes"
    d.mkdir()
    stripped = []
    for i, p in enumerate(list_scene_files(src)):
        rec = load_scene(p)
        assert rec.metric.v2 is not None and len(rec.metric.v2.ego_history) >= 2
        if i < 2:
            rec = SceneRecord(dataclasses.replace(rec.metric, v2=None), rec.scene)
            stripped.append(rec.metric.token)
        save_scene(str(d / os.path.basename(p)), rec)
    argv = ["evaluate", "--agent", "constant_velocity", "--scenes", str(d), "--metric-set", "v2", "--quiet"]
    assert main(argv + ["--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert err.count("without ego history") == 1 and "2 of 3 scenes" in err, err
    assert all(t in err for t in stripped)
    summary = (tmp_path / "o" / "summary.txt").read_text()
    assert "note: EPDMS of 2 of 3 scenes computed without ego history" in summary
    # v1.1 has no history comfort: nothing to say
    assert (
        main(["evaluate", "--agent", "constant_velocity", "--scenes", str(d), "--quiet", "--out", str(tmp_path / "v1")])
        == 0
    )
    assert "ego history" not in capsys.readouterr().err
