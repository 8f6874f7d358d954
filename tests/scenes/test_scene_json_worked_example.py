"""docs/scene_json.md's worked example, run as written: its Python files, its shell lines (``cp``, ``python FILE``,
``drivedpo ...``) in an empty folder; the printed output must be the documented one (timings aside), and the score
file what ``score_candidates_v2`` gives for the converted scene."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys

import numpy as np

from navsim_drivedpo.cli import main
from navsim_drivedpo.cli.score import V2_FILE_KEYS
from navsim_drivedpo.scenes.io import load_scene
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
DOC = os.path.join(ROOT, "docs", "scene_json.md")
HEADING = "## Worked example: a plain scene to a v2 scene and its EPDMS"


def _blocks():
    """[(language, text)] of the fenced blocks of the worked-example section, in order."""
    with open(DOC, encoding="utf-8") as f:
        text = f.read()
    assert HEADING in text, f"{DOC}: no section {HEADING!r}"
    section = text.split(HEADING, 1)[1].split("\n## ", 1)[0]
    return [(m.group(1), m.group(2)) for m in re.finditer(r"```(\w+)\n(.*?)```", section, re.S)]


def _normal(text: str) -> list:
    return [re.sub(r" in \d+\.\d+ s ", " in T s ", line.rstrip()) for line in text.strip().splitlines()]


def _run_python(name: str, cwd: str) -> str:
    out = subprocess.run([sys.executable, name], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, f"{name}: {out.stderr}"
    return out.stdout


def test_the_worked_example_runs_as_documented(tmp_path, monkeypatch, capsys):
    blocks = _blocks()
    files = {}
    for lang, body in blocks:
        first = body.splitlines()[0]
        if lang == "python":
            m = re.fullmatch(r"# (\w+\.py)", first.strip())
            assert m, f"a python block of the worked example does not start with '# NAME.py': {first!r}"
            files[m.group(1)] = body
    for name, body in files.items():
        (tmp_path / name).write_text(body)
    bash = [i for i, (lang, _) in enumerate(blocks) if lang == "bash"]
    assert len(bash) == 1
    i = bash[0]
    assert blocks[i + 1][0] == "text", "the shell block is followed by its output"
    monkeypatch.chdir(tmp_path)
    ran, printed = set(), []
    for line in blocks[i][1].strip().splitlines():
        words = shlex.split(line, comments=True)
        if not words:
            continue
        if words[0] == "cp":
            assert words[1].startswith("$CHECKOUT/"), line
            shutil.copy(os.path.join(ROOT, words[1][len("$CHECKOUT/") :]), tmp_path / words[2])
        elif words[0] == "python":
            printed.append(_run_python(words[1], str(tmp_path)))
            ran.add(words[1])
        else:
            assert words[0] == "drivedpo", line
            capsys.readouterr()
            assert main(words[1:]) == 0, line
            printed.append(capsys.readouterr().out)
    assert _normal("".join(printed)) == _normal(blocks[i + 1][1])
    # the python files the shell block does not run (show.py): run after it, each compared with its output block
    rest = [k for k, (lang, _) in enumerate(blocks) if k > i and lang == "python"]
    assert rest, "the example shows how to read the score file"
    for k in rest:
        name = blocks[k][1].splitlines()[0][2:].strip()
        assert name not in ran and blocks[k + 1][0] == "text"
        assert _normal(_run_python(name, str(tmp_path))) == _normal(blocks[k + 1][1]), name

    # what the example claims: the history without its current frame gets it from ego, float64 values kept,
    # an original frame (human filter on), and the file is the Python API's result, as for the scene file
    scene = load_scene_json(str(tmp_path / "v2.json"))
    h = scene.v2.ego_history
    assert len(h) == 4 and h[-1, 0] == scene.ego.time_us
    assert h[0, 4] == 7.0 - 0.45 and float(np.float32(h[0, 4])) != h[0, 4]  # 6.55 kept, not rounded to float32
    assert not scene.v2.synthetic and scene.v2.human_trajectory is not None
    cands = np.load(tmp_path / "cands.npy")
    res = score_candidates_v2(scene, cands, 0.5)
    again = score_candidates_v2(load_scene(str(tmp_path / "v2.scene.npz"), with_sensors=False).metric, cands, 0.5)
    with np.load(tmp_path / "epdms.npz") as z:
        for key in V2_FILE_KEYS:
            np.testing.assert_array_equal(z[key], getattr(res, key), err_msg=key)
            np.testing.assert_array_equal(getattr(again, key), getattr(res, key), err_msg=key)
