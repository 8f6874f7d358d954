"""common/threads.py: thread pools sized to the cores a process may run on."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from navsim_drivedpo.common.threads import BLAS_VARS, available_cores, use_cores


def test_available_cores_is_the_affinity():
    if hasattr(os, "sched_getaffinity"):
        assert available_cores() == len(os.sched_getaffinity(0))
    assert available_cores() >= 1


@pytest.mark.slow
def test_use_cores_in_a_child_pinned_to_one_core():
    """A process pinned to one core (as a cache or ablate worker may be) gets one thread everywhere."""
    if not hasattr(os, "sched_setaffinity"):
        pytest.skip("no CPU affinity on this platform")
    pytest.importorskip("torch")
    code = (
        "import os; os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]}); import torch; "
        "from navsim_drivedpo.common.threads import use_cores; n = use_cores(); "
        "print(n, torch.get_num_threads(), os.environ['OMP_NUM_THREADS'])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["1", "1", "1"]


def test_use_cores_explicit_and_bad(monkeypatch):
    for v in BLAS_VARS:
        monkeypatch.setenv(v, "7")
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    try:
        assert use_cores(1) == 1 and all(os.environ[v] == "1" for v in BLAS_VARS)
    finally:
        if torch is not None:
            torch.set_num_threads(before)
    with pytest.raises(ValueError, match="threads: must be >= 1"):
        use_cores(0)


def _child(code: str, env_extra=None, drop=("OMP_WAIT_POLICY",)):
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout


def test_prefer_passive_waits_sets_the_policy_before_torch_loads():
    code = (
        "import os; from navsim_drivedpo.common.threads import prefer_passive_waits; "
        "print(prefer_passive_waits(), os.environ.get('OMP_WAIT_POLICY'))"
    )
    assert _child(code).split() == ["True", "PASSIVE"]
    # a user's own choice is kept
    assert _child(code, {"OMP_WAIT_POLICY": "ACTIVE"}).split() == ["False", "ACTIVE"]


def test_prefer_passive_waits_is_a_no_op_once_torch_is_loaded():
    pytest.importorskip("torch")
    code = (
        "import os, torch; from navsim_drivedpo.common.threads import prefer_passive_waits; "
        "print(prefer_passive_waits(), os.environ.get('OMP_WAIT_POLICY', '-'))"
    )
    assert _child(code).split() == ["False", "-"]


def test_the_command_line_sets_passive_waits_for_its_commands():
    code = (
        "import os; from navsim_drivedpo.cli.main import main; "
        "rc = main(['scenes', 'show', '/nonexistent-scenes-dir']); print(rc, os.environ.get('OMP_WAIT_POLICY'))"
    )
    out = _child(code).split()
    assert out[-1] == "PASSIVE" and out[-2] != "0"
