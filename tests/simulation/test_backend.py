"""Backend selection of the scorer's hot loops: argument > $DRIVEDPO_BACKEND > numba when installed > numpy."""

import pathlib
import re

import numpy as np
import pytest

from navsim_drivedpo.simulation import backend as be


def test_explicit_argument_wins_over_the_environment(monkeypatch):
    monkeypatch.setenv(be.ENV_VAR, "numba")
    assert be.resolve_backend("numpy") == "numpy"


def test_environment_variable_overrides_the_default(monkeypatch):
    monkeypatch.setenv(be.ENV_VAR, "NumPy ")
    assert be.resolve_backend() == "numpy"


def test_default_is_numba_when_installed_else_numpy(monkeypatch):
    monkeypatch.delenv(be.ENV_VAR, raising=False)
    monkeypatch.setattr(be, "numba_available", lambda: True)
    assert be.resolve_backend() == "numba"
    monkeypatch.setattr(be, "numba_available", lambda: False)
    assert be.resolve_backend() == "numpy"


def test_unknown_backend_is_refused_naming_the_source(monkeypatch):
    with pytest.raises(ValueError, match="backend argument: unknown scorer backend 'cuda'"):
        be.resolve_backend("cuda")
    monkeypatch.setenv(be.ENV_VAR, "fortran")
    with pytest.raises(ValueError, match=r"\$DRIVEDPO_BACKEND: unknown scorer backend 'fortran'"):
        be.resolve_backend()


def test_numba_requested_without_numba_says_how_to_install(monkeypatch):
    monkeypatch.setattr(be, "numba_available", lambda: False)
    with pytest.raises(ValueError, match=r"numba is not installed \(pip install 'navsim-drivedpo\[fast\]'"):
        be.resolve_backend("numba")
    monkeypatch.setenv(be.ENV_VAR, "numba")
    with pytest.raises(ValueError, match=r"\$DRIVEDPO_BACKEND"):
        be.resolve_backend()


def test_numpy_backend_never_imports_numba(tmp_path):
    """The reference path works where numba is absent: scoring with backend numpy loads no numba module."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from navsim_drivedpo.simulation.pdm_simulator import simulate\n"
        "poses = np.zeros((3, 41, 3)); poses[:, :, 0] = np.linspace(0, 20, 41)\n"
        "s = simulate(poses, np.zeros(11), 'numpy')\n"
        "assert s.shape == (3, 41, 11)\n"
        "print('numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"


def test_simulate_defaults_follow_the_environment(monkeypatch):
    pytest.importorskip("numba")
    from navsim_drivedpo.simulation.pdm_simulator import simulate

    poses = np.zeros((4, 41, 3))
    poses[:, :, 0] = np.linspace(0, 30, 41)[None] * np.arange(1, 5)[:, None]
    start = np.zeros(11)
    start[3] = 5.0
    monkeypatch.setenv(be.ENV_VAR, "numpy")
    a = simulate(poses, start)
    monkeypatch.setenv(be.ENV_VAR, "numba")
    b = simulate(poses, start)
    assert np.abs(a - b).max() <= 1e-9 and a[:, -1, 0].min() > 10.0


#: a test of the backend's name outside the selection module: ``backend == "numba"``, ``resolve_backend(b) != ...``
_NAME_TEST = re.compile(r"""(backend\w*|resolve_backend\([^)]*\))\s*[!=]=\s*["'](numba|numpy)["']""")


def _name_tests(root: pathlib.Path):
    own = root / "simulation" / "backend.py"
    return [
        f"{p.relative_to(root)}:{i}: {line.strip()}"
        for p in sorted(root.rglob("*.py"))
        if p != own
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if _NAME_TEST.search(line)
    ]


def test_the_backend_is_chosen_in_the_selection_module_only():
    """Call sites call a stage's namespace (:class:`Stage`); none tests the backend's name itself."""
    root = pathlib.Path(be.__file__).resolve().parent.parent
    bad = _name_tests(root)
    assert not bad, "backend chosen outside simulation/backend.py (use a Stage):\n" + "\n".join(bad)


def test_name_test_detector_finds_a_planted_site(tmp_path):
    (tmp_path / "simulation").mkdir()
    (tmp_path / "simulation" / "backend.py").write_text('if name == "numba":\n    pass\n')
    (tmp_path / "m.py").write_text('def f(backend):\n    return 1 if backend == "numba" else 2\n')
    (tmp_path / "n.py").write_text('x = resolve_backend(b) != "numpy"\n')
    assert [s.split(":")[0] for s in _name_tests(tmp_path)] == ["m.py", "n.py"]


def test_stage_selects_the_namespace_of_the_resolved_backend(monkeypatch):
    stage = be.Stage("demo", numpy="numpy namespace", numba="numba namespace")
    assert stage("numpy") == "numpy namespace"
    monkeypatch.setenv(be.ENV_VAR, "numpy")
    assert stage() == "numpy namespace"
    with pytest.raises(ValueError, match="unknown scorer backend 'cuda'"):
        stage("cuda")
    if be.numba_available():
        assert stage("numba") == "numba namespace"
