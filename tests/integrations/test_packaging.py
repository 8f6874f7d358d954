"""A non-editable install (``pip install .``) carries what a NAVSIM user needs without the checkout: the default
vocabulary, the agent YAMLs (found by shipped_agent_yaml, the ablation preset and the trainer default) and the Hydra
search-path plugin, which resolves ``agent=drivedpo_agent`` to the installed copy."""

import os
import pathlib
import shutil
import subprocess
import sys
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

CHECK = textwrap.dedent("""
    import os, sys
    target = sys.argv[1]
    import navsim_drivedpo
    assert navsim_drivedpo.__file__.startswith(target), navsim_drivedpo.__file__
    from navsim_drivedpo.agent import shipped_agent_yaml
    from navsim_drivedpo.anchors import vocabulary as v
    from navsim_drivedpo.experiments.ablation_config import LIGHT_AGENT
    from navsim_drivedpo.training.trainer import TrainConfig
    paths = [shipped_agent_yaml("drivedpo_agent"), shipped_agent_yaml("drivedpo_agent_light"), LIGHT_AGENT,
             TrainConfig("s", "c", "o").agent, v.resolve_vocabulary_path(None)]
    for p in paths:
        assert p.startswith(target) and os.path.isfile(p), p
    import hydra_plugins.drivedpo_searchpath.drivedpo_searchpath as plugin
    assert plugin.__file__.startswith(target), plugin.__file__
    print("ok")
""")

COMPOSE = textwrap.dedent("""
    import sys
    from hydra import compose, initialize_config_dir
    with initialize_config_dir(config_dir=sys.argv[1], version_base=None):
        cfg = compose("main", overrides=["agent=drivedpo_agent"])
    print(cfg.agent._target_, cfg.agent.config.preset, cfg.agent.trajectory_sampling.interval_length)
""")


@pytest.mark.slow
def test_non_editable_install_has_yamls_vocabulary_and_plugin(tmp_path):
    pytest.importorskip("setuptools", minversion="61")  # --no-build-isolation builds with this one: PEP 621 needs 61
    src = tmp_path / "src"  # build from a copy, so no build folder lands in the checkout
    for d in ("navsim_drivedpo", "hydra_plugins"):
        shutil.copytree(ROOT / d, src / d, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    target = tmp_path / "site"
    cmd = [sys.executable, "-m", "pip", "install", str(src), "--target", str(target), "--no-deps"]
    r = subprocess.run(cmd + ["--no-build-isolation", "--no-index", "-q"], capture_output=True, text=True, timeout=300)
    if r.returncode != 0 and "No module named pip" in r.stderr:
        pytest.skip("pip not available")
    assert r.returncode == 0, r.stderr
    env = {k: val for k, val in os.environ.items() if k not in ("DRIVEDPO_VOCABULARY", "PYTHONPATH")}
    env.update(PYTHONPATH=str(target), DRIVEDPO_NO_NAVSIM="1")
    run = dict(cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    r = subprocess.run([sys.executable, "-c", CHECK, str(target)], **run)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr
    try:
        import hydra  # noqa: F401
    except ImportError:
        return  # the Hydra half needs hydra-core
    conf = tmp_path / "conf"
    (conf / "agent").mkdir(parents=True)
    (conf / "agent" / "ego_status_mlp_agent.yaml").write_text("_target_: some.Agent\n")
    (conf / "main.yaml").write_text("defaults:\n  - agent: ego_status_mlp_agent\n  - _self_\n")
    r = subprocess.run([sys.executable, "-c", COMPOSE, str(conf)], **run)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["navsim_drivedpo.agent.DriveDPOAgent", "default", "0.5"], r.stdout
