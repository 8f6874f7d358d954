"""Configs are validated completely before any work (issue 23, item 2): upper bounds for every size and count,
the agent YAML and its overrides checked at load time (errors name the user's config), ``--threads`` bounded."""

from __future__ import annotations

import os

import pytest

from navsim_drivedpo.agent.config_loading import shipped_agent_yaml
from navsim_drivedpo.cli.main import main
from navsim_drivedpo.experiments.ablation_config import UPPER_BOUNDS, load_config
from navsim_drivedpo.training.trainer import TrainConfig


def _one_line_usage_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("drivedpo: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)


@pytest.mark.parametrize(
    "field,value",
    [
        ("suite_scenes", 10**12),
        ("pool_trajectories", 10**12),
        ("seeds", 10**9),
        ("workers", 10**6),
        ("distill_epochs", 10**12),
        ("dpo_epochs", 10**12),
        ("anchors", 2**20),
        ("batch_size", 10**9),
        ("suite_seed", 2**40),
        ("lr", "1.0e+300"),
    ],
)
def test_ablate_config_beyond_a_bound_is_refused_before_any_work(tmp_path, capsys, field, value):
    cfg = tmp_path / "big.yaml"
    cfg.write_text(f"{field}: {value}\n")
    out = tmp_path / "out"
    assert main(["ablate", "--preset", "tiny", "--config", str(cfg), "--out", str(out)]) == 2
    _one_line_usage_error(capsys, str(cfg), field, "must be <=")
    assert not out.exists()  # nothing was started


def test_every_bound_has_a_reason():
    assert all(isinstance(hi, (int, float)) and hi > 0 and len(why) > 3 for hi, why in UPPER_BOUNDS.values())


def _agent_with(tmp_path, extra: str) -> str:
    text = open(shipped_agent_yaml("drivedpo_agent_light")).read() + extra
    p = tmp_path / "agent.yaml"
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("case", ["passwd", "target", "override_target", "override_unknown_key"])
def test_ablate_bad_agent_is_refused_at_load_naming_the_users_config(tmp_path, capsys, case):
    cfg = tmp_path / "cfg.yaml"
    needle = ""
    if case == "passwd":
        passwd = tmp_path / "passwd"
        passwd.write_text("root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/usr/sbin/nologin\n")
        cfg.write_text(f"agent: {passwd}\n")
        needle = "must be a mapping"
    elif case == "target":
        evil = _agent_with(tmp_path, "x:\n  _target_: os.system\n  command: ls\n")
        cfg.write_text(f"agent: {evil}\n")
        needle = "os.system"
    elif case == "override_target":
        cfg.write_text("agent_overrides:\n  trajectory_sampling:\n    _target_: os.system\n    command: ls\n")
        needle = "key 'agent_overrides.trajectory_sampling._target_'"
    else:
        cfg.write_text("agent_overrides:\n  bogus_key: 3\n")
        needle = "key 'agent_overrides.bogus_key'"
    out = tmp_path / "out"
    assert main(["ablate", "--preset", "tiny", "--config", str(cfg), "--out", str(out)]) == 2
    _one_line_usage_error(capsys, f"drivedpo: error: {cfg}: ", needle)
    assert not out.exists()
    with pytest.raises(ValueError, match=needle.replace("'", ".").replace("(", ".")):
        load_config("tiny", str(cfg))


@pytest.mark.parametrize("command", ["train", "ablate"])
@pytest.mark.parametrize("threads", ["-4", "0"])
def test_threads_out_of_range_is_one_line(tmp_path, capsys, command, threads):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("scenes: s\npdms_cache: c\nout: o\n")
    argv = [command, "--config", str(cfg), "--threads", threads]
    if command == "ablate":
        argv += ["--out", str(tmp_path / "out")]
    assert main(argv) == 2
    _one_line_usage_error(capsys, "--threads")


@pytest.mark.parametrize(
    "extra,needle",
    [
        ("batch_size: 1000000000\n", "batch_size"),
        ("seed: -1\n", "seed"),
        ("max_scenes: 100000000000\n", "max_scenes"),
        ("distill: {epochs: 1000000000000}\n", "distill.epochs"),
        ("dpo: {lr: 1.0e+300}\n", "dpo.lr"),
        ("dpo: {init_from: ''}\n", "dpo.init_from"),
        ("distill: 3\n", "distill"),
        ("agent_overrides: {init_checkpoint_path: ''}\n", "init_checkpoint_path"),
        ("agent_overrides: {bogus_key: 1}\n", "agent_overrides.bogus_key"),
    ],
)
def test_train_config_beyond_a_bound_is_one_line_before_any_work(tmp_path, capsys, extra, needle):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"scenes: {tmp_path / 's'}\npdms_cache: {tmp_path / 'c'}\nout: {tmp_path / 'o'}\n" + extra)
    assert main(["train", "--config", str(cfg)]) == 2
    _one_line_usage_error(capsys, str(cfg), needle)
    assert not (tmp_path / "o").exists()


def test_train_out_in_an_input_folder_is_refused_even_with_force(tmp_path, capsys):
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "keep.scene.npz").write_bytes(b"x")
    for out in (scenes, scenes / "run", tmp_path / "cache", tmp_path):
        cfg = tmp_path / "c.yaml"
        cfg.write_text(f"scenes: {scenes}\npdms_cache: {tmp_path / 'cache'}\nout: {out}\n")
        assert main(["train", "--config", str(cfg), "--force"]) == 2
        _one_line_usage_error(capsys, "field 'out'", "input folder")
    assert sorted(os.listdir(scenes)) == ["keep.scene.npz"]


def test_train_config_with_its_agent_checked_at_load(tmp_path):
    cfg = tmp_path / "c.yaml"
    agent = _agent_with(tmp_path, "_args_: [1]\n")
    cfg.write_text(f"scenes: s\npdms_cache: c\nout: o\nagent: {agent}\n")
    with pytest.raises(ValueError, match=r"c\.yaml: field 'agent': .*agent\.yaml: key '_args_'"):
        TrainConfig.load(str(cfg))
