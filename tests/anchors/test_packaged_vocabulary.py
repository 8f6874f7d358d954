"""The default vocabulary is package data: a regular (non-editable) install has it, no checkout needed."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_non_editable_install_loads_default_vocabulary(tmp_path):
    pytest.importorskip("setuptools", minversion="61")  # --no-build-isolation builds with this one: PEP 621 needs 61
    src = tmp_path / "src"  # build from a copy, so the build folder never lands in the checkout
    shutil.copytree(
        ROOT / "navsim_drivedpo", src / "navsim_drivedpo", ignore=shutil.ignore_patterns("__pycache__", "*.pyc")
    )
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    target = tmp_path / "site"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            str(src),
            "--target",
            str(target),
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-q",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if r.returncode != 0 and "No module named pip" in r.stderr:
        pytest.skip("pip not available")
    assert r.returncode == 0, r.stderr
    code = textwrap.dedent("""
        import navsim_drivedpo.anchors.vocabulary as v
        p = v.resolve_vocabulary_path(None)
        vocab = v.load_vocabulary(p)
        print(p)
        print(vocab.shape)
    """)
    env = {k: val for k, val in os.environ.items() if k not in ("DRIVEDPO_VOCABULARY", "PYTHONPATH")}
    env.update(PYTHONPATH=str(target), DRIVEDPO_NO_NAVSIM="1")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    path, shape = r.stdout.split("\n")[:2]
    assert path.startswith(str(target)), path  # the installed copy, not the checkout
    assert shape == "(256, 40, 3)"
    assert (target / "navsim_drivedpo" / "py.typed").is_file()
