"""Accepted nonsense at the command line (issue 15): impossible counts and thresholds are usage errors, a missing
scene folder is an error (not an empty table), and generate / evaluate / plot / demo never silently replace an
earlier result or mix a stale suite into a new one (docs/cli.md, "Outputs and --force")."""

from __future__ import annotations

import os

import pytest

from navsim_drivedpo.cli.main import main
from navsim_drivedpo.common.errors import OutputRefusedError
from navsim_drivedpo.scenes.io import list_scene_files


def _exit(argv) -> int:
    try:
        return main(argv)
    except SystemExit as e:  # argparse
        return int(e.code)


def _one_line(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["scenes", "generate", "--out", "{tmp}/s", "--n", "-5"], "must be >= 1"),
        (["scenes", "generate", "--out", "{tmp}/s", "--n", "0"], "must be >= 1"),
        (["cache", "stats", "{tmp}", "--tau", "nan"], "finite"),
        (["cache", "stats", "{tmp}", "--tau", "inf"], "finite"),
        (["cache", "stats", "{tmp}", "--tau", "1.5"], "must be in [0.0, 1.0]"),
        (["cache", "build", "--anchors", "a.npy", "--out", "{tmp}/c", "--scenes", "{tmp}", "--workers", "0"], ">= 1"),
        (["demo", "--out", "{tmp}/d", "--n", "-1"], "must be >= 1"),
        (["plot", "training", "--log", "x.jsonl", "--out", "{tmp}/x.png", "--force", "--force"], None),
    ],
)
def test_impossible_numbers_are_usage_errors(tmp_path, capsys, argv, needle):
    argv = [x.replace("{tmp}", str(tmp_path)) for x in argv]
    if needle is None:  # a repeated flag is fine: the control case (the log is missing: exit 2 for that reason)
        assert _exit(argv) == 2
        assert "x.jsonl" in capsys.readouterr().err
        return
    assert _exit(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err, err
    assert not os.path.exists(tmp_path / "s") and not os.path.exists(tmp_path / "d")


def test_scenes_show_of_nothing_is_an_error(tmp_path, capsys):
    assert main(["scenes", "show", str(tmp_path / "nope")]) == 2
    _one_line(capsys, "nope", "no such directory")
    assert main(["scenes", "show", str(tmp_path)]) == 2
    _one_line(capsys, "no scene files")
    (tmp_path / "f").write_text("x")
    assert main(["scenes", "show", str(tmp_path / "f")]) == 2
    _one_line(capsys, "not a directory")
    for bad in ("{", '{"scenes": 3}', '{"other": []}'):
        (tmp_path / "manifest.json").write_text(bad)
        assert main(["scenes", "show", str(tmp_path)]) == 2
        _one_line(capsys, "manifest.json", "not a valid suite manifest")


def _gen(out, n, seed, *extra):
    return main(
        [
            "scenes",
            "generate",
            "--out",
            str(out),
            "--n",
            str(n),
            "--seed",
            str(seed),
            "--quiet",
            "--families",
            "lead_braking",
            *extra,
        ]
    )


@pytest.mark.slow
def test_regenerating_into_a_folder_with_stale_scenes(tmp_path, capsys):
    out = tmp_path / "suite"
    assert _gen(out, 2, 0) == 0
    first = sorted(list_scene_files(str(out)))
    assert len(first) == 2
    (out / "notes.txt").write_text("mine")
    capsys.readouterr()
    # the same command again (and a smaller suite of the same seed): resumed, nothing refused
    assert _gen(out, 2, 0) == 0 and _gen(out, 3, 0) == 0
    # another seed: its files would sit beside the old ones and `cache build` would take both in
    before = {p: os.path.getmtime(p) for p in list_scene_files(str(out))}
    capsys.readouterr()
    assert _gen(out, 2, 1) == 2
    _one_line(capsys, "scene files of another suite", "--force")
    assert {p: os.path.getmtime(p) for p in list_scene_files(str(out))} == before
    # --force: our scene files go, the user's file stays, only the new suite is left
    assert _gen(out, 2, 1, "--force") == 0
    now = list_scene_files(str(out))
    assert len(now) == 2 and not set(now) & set(first)
    assert (out / "notes.txt").read_text() == "mine"
    import json

    assert json.loads((out / "manifest.json").read_text())["seed"] == 1


def test_evaluate_refuses_earlier_results_and_input_folders(tmp_path, capsys):
    out = tmp_path / "suite"
    assert _gen(out, 2, 3) == 0
    ev = tmp_path / "eval"
    ev.mkdir()
    (ev / "pdm_scores.csv").write_text("earlier results")
    capsys.readouterr()
    argv = ["evaluate", "--agent", "constant_velocity", "--scenes", str(out), "--out", str(ev), "--quiet"]
    assert main(argv) == 2
    _one_line(capsys, "results of an earlier run", "pdm_scores.csv", "--force")
    assert (ev / "pdm_scores.csv").read_text() == "earlier results"
    # --out naming the scene folder: always refused
    assert main(["evaluate", "--agent", "human", "--scenes", str(out), "--out", str(out), "--force"]) == 2
    _one_line(capsys, "names an input")
    # several agents: each one's sub-folder is checked
    (ev / "human").mkdir()
    (ev / "human" / "summary.txt").write_text("x")
    assert main(["evaluate", "--agent", "constant_velocity", "human", "--scenes", str(out), "--out", str(ev)]) == 2
    _one_line(capsys, "human", "summary.txt")
    assert main(argv + ["--force"]) == 0
    assert (ev / "pdm_scores.csv").read_text() != "earlier results"


def test_plot_refuses_inputs_and_existing_outputs(tmp_path, capsys):
    log = tmp_path / "m.jsonl"
    log.write_text('{"step": 0, "loss": 1.0}\n')
    png = tmp_path / "x.png"
    png.write_bytes(b"earlier")
    assert main(["plot", "training", "--log", str(log), "--out", str(png)]) == 2
    _one_line(capsys, "exists", "--force")
    assert main(["plot", "training", "--log", str(log), "--out", str(log), "--force"]) == 2
    _one_line(capsys, "names an input")
    assert log.read_text().startswith('{"step"') and png.read_bytes() == b"earlier"
    csv = tmp_path / "pdm_scores.csv"
    csv.write_text("token,score\n")
    assert main(["plot", "scores", "--csv", str(csv), "--out", str(csv), "--force"]) == 2
    _one_line(capsys, "names an input")
    scene = tmp_path / "a.scene.npz"
    scene.write_bytes(b"x")
    assert main(["plot", "scene", "--scene", str(scene), "--out", str(scene), "--force"]) == 2
    _one_line(capsys, "names an input")
    sens = tmp_path / "figs"
    sens.mkdir()
    assert main(["plot", "sensors", "--scenes", str(sens), "--out", str(sens), "--force"]) == 2
    _one_line(capsys, "names an input")
    (sens / "sensors_lead_braking.png").write_bytes(b"earlier")
    assert main(["plot", "sensors", "--scenes", str(tmp_path / "s"), "--out", str(sens)]) == 2
    _one_line(capsys, "sensors_lead_braking.png", "--force")


def test_demo_folder_rules(tmp_path, capsys):
    from navsim_drivedpo.cli.demo import DEMO_PARAMS, prepare_demo_dir

    out = tmp_path / "demo"
    params = {"n": 13, "seed": 3, "anchors": 8, "distill_epochs": 1, "dpo_epochs": 1}
    prepare_demo_dir(str(out), params, force=False)  # a new folder
    (out / "results.md").write_text("earlier")
    (out / "scenes").mkdir()
    (out / "anchors_8.npy").write_bytes(b"v")
    prepare_demo_dir(str(out), params, force=False)  # the same parameters: continued (make demo twice)
    assert (out / "results.md").read_text() == "earlier"
    with pytest.raises(OutputRefusedError, match=r"other parameters \(n 13 -> 20, anchors 8 -> 16\)"):
        prepare_demo_dir(str(out), dict(params, n=20, anchors=16), force=False)
    (out / "thesis.tex").write_text("mine")
    with pytest.raises(OutputRefusedError, match="files a demo does not write .thesis.tex"):
        prepare_demo_dir(str(out), params, force=False)
    # the CLI refuses before any work, in one line
    assert main(["demo", "--out", str(out), "--n", "13", "--seed", "3", "--anchors", "8"]) == 2
    _one_line(capsys, "thesis.tex", "--force")
    prepare_demo_dir(str(out), dict(params, n=20), force=True)  # ours removed, the user's file kept
    assert sorted(os.listdir(out)) == [DEMO_PARAMS, "thesis.tex"]
    assert (out / "thesis.tex").read_text() == "mine"
