"""``drivedpo scenes export-navsim``: the scene plan, NAVSIM's log names, and bad input refused with the file,
field and reason before anything is written (no geopandas / NAVSIM needed)."""

from pathlib import Path

import numpy as np
import pytest

from navsim_drivedpo.cli.exit_codes import USAGE
from navsim_drivedpo.cli.main import main as drivedpo
from navsim_drivedpo.integrations import navsim_export, navsim_splits
from navsim_drivedpo.integrations.openscene_logs import pcd_bytes


def _navsim_copy(tmp_path, n_logs: int = 3) -> Path:
    root = tmp_path / "navsim_copy"
    (root / navsim_splits.SPLIT_DIR / "scene_filter").mkdir(parents=True)
    (root / navsim_splits.LOG_SPLIT).parent.mkdir(parents=True)
    lines = []
    for key in navsim_splits.LOG_KINDS:
        lines.append(f"{key}:")
        lines += [f"  - '2021.01.01.00.00.00_veh-00_{key}_{i:05d}'" for i in range(n_logs)]
    (root / navsim_splits.LOG_SPLIT).write_text("\n".join(lines) + "\n")
    return root


def test_plan_order_and_generator_indices():
    plan = navsim_export.plan_scenes(["a", "b"], train=2, val=3, test=1)
    assert [p[0] for p in plan] == ["e2e_tiny_trainval"] * 7 + ["e2e_tiny_test"] * 2
    assert [p[1] for p in plan] == ["a", "a", "b", "b", "a", "b", "a", "a", "b"]  # val spread over the families
    assert [p[2] for p in plan] == list(range(9))
    assert [p[3] for p in plan] == ["train_logs"] * 4 + ["val_logs"] * 3 + ["test_logs"] * 2


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(train=-1, val=0, test=0), "--train: .* >= 0, got -1"),
        (dict(train=0, val=0, test=0), "no scenes to write"),
        (dict(train=1, val=True, test=0), "--val: .* got True"),
    ],
)
def test_plan_refuses_bad_counts(kwargs, match):
    with pytest.raises(ValueError, match=match):
        navsim_export.plan_scenes(["a"], **kwargs)


def test_log_names_from_navsim_lists(tmp_path):
    root = _navsim_copy(tmp_path)
    assert navsim_splits.navsim_log_names(str(root), "val_logs", 2) == [
        "2021.01.01.00.00.00_veh-00_val_logs_00000",
        "2021.01.01.00.00.00_veh-00_val_logs_00001",
    ]
    with pytest.raises(ValueError, match=r"default_train_val_test_log_split.yaml: test_logs: 3 log names, fewer"):
        navsim_splits.navsim_log_names(str(root), "test_logs", 4)
    with pytest.raises(FileNotFoundError, match="no NAVSIM log-split list"):
        navsim_splits.navsim_log_names(str(tmp_path / "nowhere"), "test_logs", 1)


def test_split_configs_refuse_a_git_checkout_and_an_unknown_version(tmp_path):
    root = _navsim_copy(tmp_path)
    with pytest.raises(ValueError, match="--version: unknown NAVSIM version 'v3'"):
        navsim_splits.write_split_configs(str(root), "v3")
    (root / ".git").mkdir()
    with pytest.raises(ValueError, match="a git checkout; give a copy"):
        navsim_splits.write_split_configs(str(root), "v1.1")


def test_split_configs_name_the_command(tmp_path):
    root = _navsim_copy(tmp_path)
    for version in navsim_splits.NAVSIM_VERSIONS:
        for p in navsim_splits.write_split_configs(str(root), version):
            assert Path(p).read_text().splitlines()[0].startswith("# ")
            assert "drivedpo scenes export-navsim" in Path(p).read_text().splitlines()[0]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--families", "lead_braking", "no_such_family"], "--families: unknown family 'no_such_family'"),
        (["--train", "0", "--val", "0", "--test", "0"], "no scenes to write"),
        (["--train", "5"], "train_logs: 3 log names, fewer than the 25"),
    ],
)
def test_cli_refuses_bad_input_before_writing(tmp_path, capsys, extra, message):
    root = _navsim_copy(tmp_path)
    out = tmp_path / "data"
    out.mkdir()
    (out / "navsim_logs").mkdir()  # an earlier dataset: left alone when the input is refused
    argv = ["scenes", "export-navsim", "--out", str(out), "--navsim-root", str(root)]
    assert drivedpo(argv + extra) == USAGE
    assert message in capsys.readouterr().err
    assert (out / "navsim_logs").is_dir()


def test_cli_refuses_negative_counts_and_unknown_versions(tmp_path, capsys):
    argv = ["scenes", "export-navsim", "--out", str(tmp_path), "--navsim-root", str(tmp_path)]
    for extra in (["--test", "-1"], ["--version", "v3"]):
        with pytest.raises(SystemExit) as e:
            drivedpo(argv + extra)
        assert e.value.code == USAGE


def test_pcd_is_binary_float32_points():
    pc = np.arange(12, dtype=np.float32).reshape(6, 2)
    data = pcd_bytes(pc)
    header, body = data.split(b"DATA binary\n")
    assert b"FIELDS x y z intensity ring lidar_info" in header and b"POINTS 2" in header
    np.testing.assert_array_equal(np.frombuffer(body, np.float32).reshape(2, 6), pc.T)
