"""The remaining one-line gaps (issue 23, item 5): each case is one ``drivedpo: error:`` line naming the file or
option and the reason, exit 2, never a traceback."""

from __future__ import annotations

import os

import numpy as np
import pytest

from navsim_drivedpo.cli.main import main

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2")


def _one_line(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("drivedpo: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


@pytest.mark.parametrize("interval", ["1e-300", "0", "-0.1", "1e300", "nan"])
def test_score_interval_out_of_range_is_a_usage_error(tmp_path, capsys, interval):
    """``score --interval=1e-300`` was a ZeroDivisionError traceback."""
    scene = os.path.join(FIX, "scenes", "v2_red_light_stopline.json")
    cands = str(tmp_path / "c.npy")
    np.save(cands, np.zeros((2, 8, 3)))
    with pytest.raises(SystemExit) as e:
        main(
            [
                "score",
                "--scene",
                scene,
                "--candidates",
                cands,
                f"--interval={interval}",
                "--out",
                str(tmp_path / "o.npz"),
            ]
        )
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--interval" in err and "Traceback" not in err
    assert not (tmp_path / "o.npz").exists()


def test_disk_full_names_the_path(tmp_path, capsys, monkeypatch):
    """A real disk full fails in write / fsync with ENOSPC and no file name: the message names the file now."""
    import errno

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    out = tmp_path / "x.scene.npz"
    scene = os.path.join(FIX, "scenes", "v2_red_light_stopline.json")
    assert main(["scenes", "import-json", scene, "--out", str(out)]) == 2
    _one_line(capsys, str(out), "No space left on device")
    assert not out.exists() and not [f for f in os.listdir(tmp_path) if f.startswith(".tmp")]


@pytest.mark.parametrize("value,column", [(1e30, 0), (-1e30, 1), (1e30, 2)])
def test_submit_check_refuses_poses_beyond_their_bounds(tmp_path, capsys, value, column):
    import pickle

    from navsim_drivedpo.common.dataclasses import Trajectory, TrajectorySampling
    from navsim_drivedpo.evaluation.submission import build_submission

    poses = np.zeros((8, 3))
    poses[2, column] = value
    preds = {"tok0": Trajectory(poses, TrajectorySampling(num_poses=8, interval_length=0.5))}
    meta = dict(team_name="t", authors="a", email="e@x", institution="i", country="c")
    path = tmp_path / "s.pkl"
    with open(path, "wb") as fh:
        pickle.dump(build_submission(preds, **meta), fh)
    assert main(["submit", "--check", str(path)]) == 1
    out = capsys.readouterr().out
    assert f"tok0: pose 2, column {column} is {value:g}, beyond" in out, out
    poses[2, column] = 3.0  # an ordinary pose passes
    with open(path, "wb") as fh:
        pickle.dump(build_submission(preds, **meta), fh)
    assert main(["submit", "--check", str(path)]) == 0


def _rewrite_header(src, dst, change):
    import json

    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(arrays["header"].tobytes().decode("utf-8"))
    change(header)
    arrays["header"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)


@pytest.fixture(scope="module")
def one_scene(tmp_path_factory):
    from navsim_drivedpo.scenes.io import list_scene_files
    from navsim_drivedpo.synthetic.generator import generate_suite

    d = str(tmp_path_factory.mktemp("one"))
    generate_suite(d, 1, seed=3, progress=False)
    return list_scene_files(d)[0]


def _cameras_of_one_value(h):
    h["scene"]["cameras"] = [[c[0]] for c in h["scene"]["cameras"]]


def _extra_as_pairs_of_one(h):
    h["metric"]["extra"] = [["x"]]


@pytest.mark.parametrize("change", [_cameras_of_one_value, _extra_as_pairs_of_one], ids=["cameras", "extra"])
def test_a_malformed_scene_header_names_the_file(tmp_path, one_scene, change):
    """A header entry of the wrong shape (``cameras`` pairs of one value: "not enough values to unpack") is a
    SceneFormatError naming the file and the header (was: a bare ValueError)."""
    from navsim_drivedpo.common.errors import SceneFormatError
    from navsim_drivedpo.scenes.io import load_scene

    bad = str(tmp_path / "bad.scene.npz")
    _rewrite_header(one_scene, bad, change)
    with pytest.raises(SceneFormatError) as e:
        load_scene(bad)
    assert str(e.value).startswith(f"{bad}: field ") and "\n" not in str(e.value)


def test_a_duplicated_key_in_a_scene_header_is_refused(tmp_path, one_scene):
    from navsim_drivedpo.common.errors import SceneFormatError
    from navsim_drivedpo.scenes.io import load_scene

    with np.load(one_scene) as z:
        arrays = {k: z[k] for k in z.files}
    text = arrays["header"].tobytes().decode("utf-8")
    arrays["header"] = np.frombuffer(("{" + '"format": "x", ' + text[1:]).encode("utf-8"), dtype=np.uint8)
    bad = str(tmp_path / "dup.scene.npz")
    with open(bad, "wb") as fh:
        np.savez(fh, **arrays)
    with pytest.raises(SceneFormatError, match="duplicate key 'format'"):
        load_scene(bad)


@pytest.fixture(scope="module")
def small_cache(tmp_path_factory):
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from relhelpers import FAKE, suite_and_anchors

    e = suite_and_anchors(tmp_path_factory.mktemp("gtrs"), 3)
    e["cache"] = str(e["dir"] / "cache")
    argv = ["cache", "build", "--anchors", e["anchors"], "--scenes", e["scenes"], "--out", e["cache"], "--quiet"]
    assert main(argv + ["--scorer", FAKE]) == 0
    return e


def test_export_gtrs_into_the_cache_folder_is_refused(small_cache, tmp_path, capsys):
    from navsim_drivedpo.caches.verify import verify_cache

    cache = small_cache["cache"]
    capsys.readouterr()
    for out in (os.path.join(cache, "shards", "x.pkl"), os.path.join(cache, "x.pkl")):
        assert main(["cache", "export-gtrs", cache, "--out", out]) == 2
        _one_line(capsys, out, "inside the cache folder")
        assert not os.path.exists(out)
    assert verify_cache(cache) == []
    assert main(["cache", "export-gtrs", cache, "--out", str(tmp_path / "ok.pkl")]) == 0


@pytest.mark.parametrize("bomb", ["bytearray", "binbytes8", "ndarray"])
def test_import_gtrs_pickle_bomb_refusals_name_the_file(small_cache, tmp_path, capsys, bomb):
    import struct

    bombs = {
        "bytearray": b"\x80\x04cbuiltins\nbytearray\n\x8a\x05\x00^\xd0\xb2\x00\x85R.",
        "binbytes8": b"\x80\x05\x8e" + struct.pack("<Q", 3_000_000_000) + b"abc.",
        "ndarray": b"\x80\x04cnumpy\nndarray\n\x8a\x05\x00^\xd0\xb2\x00\x85\x85R.",
    }
    pkl = tmp_path / f"{bomb}.pkl"
    pkl.write_bytes(bombs[bomb])
    capsys.readouterr()
    argv = ["cache", "import-gtrs", str(pkl), "--anchors", small_cache["anchors"], "--out", str(tmp_path / "c")]
    assert main(argv) == 2
    _one_line(capsys, f"drivedpo: error: {pkl}: ")
