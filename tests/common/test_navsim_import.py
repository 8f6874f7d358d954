"""NAVSIM import fallback: only "NAVSIM / nuPlan not installed" falls back to the stand-ins silently; a broken
install is reported (NavsimImportError naming the module and DRIVEDPO_NO_NAVSIM=1).

Each case imports the package in a fresh interpreter with a fake ``navsim`` (and ``nuplan``) on sys.path. An
installed NAVSIM / nuplan-devkit (NAVSIM's own environment, an editable install, DRIVEDPO_NAVSIM_ROOT) is hidden
from that interpreter: ``navsim`` and ``nuplan`` are found in the fake site only, so "not installed" means that.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

NUPLAN_OK = {
    "nuplan/__init__.py": "",
    "nuplan/planning/__init__.py": "",
    "nuplan/planning/simulation/__init__.py": "",
    "nuplan/planning/simulation/trajectory/__init__.py": "",
    "nuplan/planning/simulation/trajectory/trajectory_sampling.py": "class TrajectorySampling:\n    pass\n",
}
CLASSES = (
    "Trajectory",
    "Camera",
    "Cameras",
    "Lidar",
    "EgoStatus",
    "AgentInput",
    "Annotations",
    "SceneMetadata",
    "Frame",
    "Scene",
    "SensorConfig",
)
NAVSIM_DATACLASSES_OK = "".join(f"class {c}:\n    pass\n" for c in CLASSES)


# Runs first in the child: a meta-path finder ahead of every other (site-packages, .pth paths, editable-install
# finders) that resolves the top-level navsim / nuplan packages in the fake site only, and reports them missing
# (ModuleNotFoundError, as for a machine without them) when the fake site lacks them.
ONLY_FAKE_SITE = """
import importlib.machinery, sys
class _OnlyFakeSite:
    def find_spec(self, name, path=None, target=None):
        if name not in ("navsim", "nuplan"):
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, [{site!r}])
        if spec is None:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return spec
sys.meta_path.insert(0, _OnlyFakeSite())
"""


def _run(tmp_path, files, code, no_navsim=None):
    site = tmp_path / "site"
    for rel, text in files.items():
        f = site / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    env = dict(os.environ)
    for var in ("DRIVEDPO_NO_NAVSIM", "DRIVEDPO_NAVSIM_ROOT", "DRIVEDPO_NUPLAN_ROOT"):
        env.pop(var, None)
    if no_navsim is not None:
        env["DRIVEDPO_NO_NAVSIM"] = no_navsim
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(ROOT)])
    return subprocess.run(
        [sys.executable, "-c", ONLY_FAKE_SITE.format(site=str(site)) + textwrap.dedent(code)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _navsim(dataclasses_src, extra=None):
    files = {"navsim/__init__.py": "", "navsim/common/__init__.py": "", "navsim/common/dataclasses.py": dataclasses_src}
    files.update(extra or {})
    return files


IMPORT_DC = "import navsim_drivedpo.common.dataclasses as d; print('USING', d.USING_NAVSIM)"


def test_not_installed_falls_back_silently(tmp_path):
    r = _run(tmp_path, {}, IMPORT_DC)
    assert r.returncode == 0, r.stderr
    assert "USING False" in r.stdout and r.stderr == ""


def test_navsim_without_nuplan_falls_back_silently(tmp_path):
    r = _run(tmp_path, _navsim("import nuplan.planning  # absent\n"), IMPORT_DC)
    assert r.returncode == 0, r.stderr
    assert "USING False" in r.stdout


def test_working_navsim_is_used(tmp_path):
    r = _run(tmp_path, {**_navsim(NAVSIM_DATACLASSES_OK), **NUPLAN_OK}, IMPORT_DC)
    assert r.returncode == 0, r.stderr
    assert "USING True" in r.stdout


def test_import_error_inside_navsim_is_reported(tmp_path):
    broken = "from nuplan.common.actor_state.state_representation import StateSE2  # gone in this nuplan\n"
    r = _run(tmp_path, {**_navsim(broken), **NUPLAN_OK}, IMPORT_DC)
    assert r.returncode != 0
    assert "NavsimImportError" in r.stderr
    assert "navsim.common.dataclasses" in r.stderr and "DRIVEDPO_NO_NAVSIM=1" in r.stderr


def test_attribute_error_is_reported(tmp_path):
    # a NAVSIM whose dataclasses module lacks a class we re-export, and one that raises AttributeError on import
    r = _run(tmp_path, {**_navsim("class Trajectory:\n    pass\n"), **NUPLAN_OK}, IMPORT_DC)
    assert r.returncode != 0 and "NavsimImportError" in r.stderr and "AttributeError" in r.stderr
    r = _run(tmp_path, {**_navsim("import os\nos.no_such_thing\n"), **NUPLAN_OK}, IMPORT_DC)
    assert r.returncode != 0 and "NavsimImportError" in r.stderr and "DRIVEDPO_NO_NAVSIM=1" in r.stderr


def test_broken_install_with_no_navsim_uses_stand_ins(tmp_path):
    r = _run(tmp_path, {**_navsim("raise ImportError('broken')\n"), **NUPLAN_OK}, IMPORT_DC, no_navsim="1")
    assert r.returncode == 0, r.stderr
    assert "USING False" in r.stdout


@pytest.mark.slow
def test_broken_navsim_agent_module_is_reported(tmp_path):
    files = {
        **_navsim(NAVSIM_DATACLASSES_OK),
        **NUPLAN_OK,
        "navsim/planning/__init__.py": "",
        "navsim/planning/training/__init__.py": "",
        "navsim/planning/training/abstract_feature_target_builder.py": (
            "class AbstractFeatureBuilder:\n    pass\nclass AbstractTargetBuilder:\n    pass\n"
        ),
        "navsim/agents/__init__.py": "",
        "navsim/agents/abstract_agent.py": "raise ImportError('cannot import name Foo from nuplan')\n",
    }
    r = _run(tmp_path, files, "import navsim_drivedpo.agent._navsim")
    assert r.returncode != 0
    assert "NavsimImportError" in r.stderr and "navsim.agents.abstract_agent" in r.stderr
    assert "DRIVEDPO_NO_NAVSIM=1" in r.stderr
