"""``drivedpo anchors build`` through register(), human trajectories at 10 Hz from scene files."""

import argparse
import json

import numpy as np
import pytest

from navsim_drivedpo.anchors import (
    human_trajectory_10hz,
    load_vocabulary,
    resample_poses,
    trajectories_from_navsim_logs,
)
from navsim_drivedpo.cli.anchors import register
from navsim_drivedpo.scenes.io import list_scene_files, load_scene


def _run(argv):
    p = argparse.ArgumentParser(prog="drivedpo")
    sub = p.add_subparsers(dest="command", required=True)
    register(sub)
    a = p.parse_args(argv)
    return a.func(a)


@pytest.fixture(scope="module")
def suite(synthetic_suite):
    return synthetic_suite(8, seed=3)


@pytest.mark.slow
def test_build_writes_vocabulary_and_sidecar_deterministically(suite, tmp_path, capsys):
    out1, out2 = tmp_path / "a" / "v.npy", tmp_path / "b" / "v.npy"
    assert _run(["anchors", "build", "--scenes", suite, "--n", "5", "--out", str(out1), "--seed", "4", "--quiet"]) == 0
    assert _run(["anchors", "build", "--scenes", suite, "--n", "5", "--out", str(out2), "--seed", "4", "--quiet"]) == 0
    assert out1.read_bytes() == out2.read_bytes()
    v = load_vocabulary(str(out1))
    assert v.shape == (5, 40, 3)
    meta = json.load(open(tmp_path / "a" / "v.json"))
    assert meta["n"] == 5 and meta["seed"] == 4 and meta["data"]["kind"] == "scenes"
    assert meta["data"]["num_trajectories"] == 8 and meta["data"]["suite"]["seed"] == 3
    assert meta["command"] == f"drivedpo anchors build --scenes {suite} --n 5 --out {out1} --seed 4"
    assert len(meta["sha256"]) == 64
    assert (
        _run(
            [
                "anchors",
                "build",
                "--scenes",
                suite,
                "--n",
                "3",
                "--out",
                str(tmp_path / "v8.npy"),
                "--poses",
                "8",
                "--quiet",
            ]
        )
        == 0
    )
    assert load_vocabulary(str(tmp_path / "v8.npy")).shape == (3, 8, 3)
    assert _run(["anchors", "info", str(out1)]) == 0
    assert "5 anchors x 40 poses at 0.1 s" in capsys.readouterr().out


def test_build_errors(suite, tmp_path):
    with pytest.raises(ValueError, match="k=50"):
        _run(["anchors", "build", "--scenes", suite, "--n", "50", "--out", str(tmp_path / "v.npy"), "--quiet"])
    with pytest.raises(FileNotFoundError, match="no \\*.scene.npz"):
        _run(["anchors", "build", "--scenes", str(tmp_path), "--n", "2", "--out", str(tmp_path / "v.npy"), "--quiet"])
    with pytest.raises(SystemExit):  # exactly one source
        _run(["anchors", "build", "--n", "2", "--out", str(tmp_path / "v.npy")])


def test_navsim_logs_need_navsim(tmp_path, hide_navsim, capsys):
    with pytest.raises(RuntimeError, match="NAVSIM v1.1"):
        trajectories_from_navsim_logs(str(tmp_path))
    assert (
        _run(
            [
                "anchors",
                "build",
                "--navsim-logs",
                str(tmp_path),
                "--n",
                "4",
                "--out",
                str(tmp_path / "v.npy"),
                "--quiet",
            ]
        )
        == 2
    )
    assert "needs NAVSIM v1.1" in capsys.readouterr().err
    assert not (tmp_path / "v.npy").exists()


def test_human_trajectory_sources(suite):
    import copy

    for path in list_scene_files(suite)[:4]:
        m = load_scene(path, with_sensors=False).metric
        assert m.reference_origin == "pdm_closed"  # the generator stores NAVSIM's reference, not the human
        traj, src = human_trajectory_10hz(m)
        assert src == "human_interpolated" and traj.shape == (40, 3)
        np.testing.assert_allclose(traj, resample_poses(m.human_trajectory, 0.5, 40, 0.1, wrap=False))
        np.testing.assert_allclose(traj[4::5, :2], m.human_trajectory[:, :2], atol=1e-9)
        # an expert reference (10 Hz human, global frame) is used directly
        e = copy.deepcopy(m)
        x0, y0, h0 = e.ego.rear_axle
        c, s_ = np.cos(h0), np.sin(h0)
        ref = np.zeros((51, 8))
        ref[1:41, 0] = x0 + c * traj[:, 0] - s_ * traj[:, 1]
        ref[1:41, 1] = y0 + s_ * traj[:, 0] + c * traj[:, 1]
        ref[1:41, 2] = h0 + traj[:, 2]
        ref[0, :3] = e.ego.rear_axle
        ref[41:, :3] = ref[40, :3]
        e.reference, e.reference_origin = ref, "expert"
        traj2, src2 = human_trajectory_10hz(e)
        assert src2 == "expert_reference"
        np.testing.assert_allclose(traj2[:, :2], traj[:, :2], atol=1e-6)
