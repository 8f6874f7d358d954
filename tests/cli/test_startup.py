"""Start-up is cheap: building the parser imports no heavy library, ``drivedpo score`` imports no torch.

Behaviour checks in a fresh interpreter (``python -c``), not timings: the figures are in the closing notes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
HEAVY = ("torch", "pandas", "scipy", "matplotlib")


def _loaded(code: str, **env: str) -> dict:
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n"
    run_env = {**os.environ, **env}
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=300, env=run_env
    )
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_building_the_parser_imports_nothing_heavy():
    mods = _loaded("from navsim_drivedpo.cli.main import build_parser\nbuild_parser().format_help()")
    assert not mods & set(HEAVY + ("numpy",)), sorted(mods & set(HEAVY + ("numpy",)))


def test_help_imports_nothing_heavy():
    code = (
        "from navsim_drivedpo.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit as e:\n"
        "    assert e.code == 0\n"
    )
    assert not _loaded(code) & set(HEAVY)


@pytest.mark.slow
def test_score_imports_no_torch(tmp_path):
    scene = os.path.join(ROOT, "tests", "fixtures", "scenes_json", "straight_3lane_lead.json")
    code = (
        "import numpy as np\n"
        f"np.save({str(tmp_path / 'c.npy')!r}, np.zeros((4, 8, 3)))\n"
        "from navsim_drivedpo.cli import main\n"
        f"assert main(['score', '--scene', {scene!r}, '--candidates', {str(tmp_path / 'c.npy')!r}, '--interval', '0.5',"
        f" '--out', {str(tmp_path / 'r.npz')!r}]) == 0\n"
    )
    mods = _loaded(code)
    assert "torch" not in mods and "pandas" not in mods and "matplotlib" not in mods
    assert (tmp_path / "r.npz").exists()


@pytest.mark.slow
def test_score_v2_imports_no_torch(tmp_path):
    """``score --metric-set v2``, log replay and reactive (a reactive fixture scene with its lane graph)."""
    fix = os.path.join(ROOT, "tests", "fixtures")
    scene = os.path.join(fix, "navsim_v2", "scenes", "v2_red_light_stopline.json")
    lanes = os.path.join(fix, "navsim_v2_reactive", "scenes", "straight_3lane_lead.json")
    c, r1, r2 = (str(tmp_path / n) for n in ("c.npy", "r1.npz", "r2.npz"))
    code = (
        "import numpy as np\n"
        f"np.save({c!r}, np.zeros((4, 8, 3)))\n"
        "from navsim_drivedpo.cli import main\n"
        f"assert main(['score', '--scene', {scene!r}, '--candidates', {c!r}, '--interval', '0.5', '--out', {r1!r},"
        " '--metric-set', 'v2']) == 0\n"
        f"assert main(['score', '--scene', {lanes!r}, '--candidates', {c!r}, '--interval', '0.5', '--out', {r2!r},"
        " '--metric-set', 'v2', '--traffic', 'reactive']) == 0\n"
    )
    mods = _loaded(code)
    assert "torch" not in mods and "pandas" not in mods and "matplotlib" not in mods
    assert (tmp_path / "r1.npz").exists() and (tmp_path / "r2.npz").exists()


@pytest.mark.slow
def test_package_inits_stay_lazy_and_complete():
    """Importing the light module of a package loads no torch; every public name still resolves."""
    # our own imports: with NAVSIM importable, common.dataclasses loads NAVSIM's, whose import chain (nuPlan) has torch
    mods = _loaded("import navsim_drivedpo.evaluation.common, navsim_drivedpo.caches.format", DRIVEDPO_NO_NAVSIM="1")
    assert "torch" not in mods and "pandas" not in mods
    code = (
        "import importlib\n"
        "for p in ('agent', 'caches', 'evaluation', 'scoring'):\n"
        "    m = importlib.import_module('navsim_drivedpo.' + p)\n"
        "    for n in getattr(m, '__all__', None) or list(m._LAZY):\n"
        "        getattr(m, n)\n"
        "    for n in m._LAZY:\n"
        "        assert n in dir(m)\n"
    )
    _loaded(code)
