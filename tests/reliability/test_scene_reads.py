"""Bounded scene reads (issue 15): only regular files are read, ``.npz`` members are size-checked against
their zip and npy headers before decompression, unknown members are refused."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

from navsim_drivedpo.cli.main import main
from navsim_drivedpo.common.errors import SceneFormatError
from navsim_drivedpo.scenes.io import MAX_SCENE_BYTES, load_scene, save_scene
from navsim_drivedpo.scenes.scene_json import load_metric_scene, load_scene_json
from navsim_drivedpo.synthetic.generator import generate_scene

from scenebombs import deflate_prefix_then_zeros, npy_header, write_zip, zero_bomb_scene

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
CANDS = os.path.join(ROOT, "tests", "fixtures", "navsim", "candidates_small.npy")


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    p = str(tmp_path_factory.mktemp("scene") / "a.scene.npz")
    save_scene(p, generate_scene("lead_braking", 0, 1))
    return p


@pytest.fixture(scope="module")
def bomb(scene_file, tmp_path_factory):
    p = str(tmp_path_factory.mktemp("bomb") / "bomb.scene.npz")
    size = zero_bomb_scene(scene_file, p, "map_coords", 4.0)
    assert size > 3.9e9 and os.path.getsize(p) < 30e6  # a 4 GB member in a ~25 MB file
    return p


def _one_line(capsys, *needles):
    err = capsys.readouterr().err
    assert err.startswith("drivedpo: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err


def _members(path):
    with zipfile.ZipFile(path) as zf:
        return [(i.filename, zf.read(i)) for i in zf.infolist()]


@pytest.fixture
def fifo(tmp_path):
    p = str(tmp_path / "scene.scene.npz")
    os.mkfifo(p)
    return p


@pytest.mark.parametrize("kind", ["dev_zero", "fifo", "directory"])
def test_only_regular_files_are_read(kind, fifo, tmp_path):
    """/dev/zero, a FIFO with no writer (would hang a plain open) and a folder: refused, nothing read."""
    path = {"dev_zero": "/dev/zero", "fifo": fifo, "directory": str(tmp_path)}[kind]
    for load in (load_scene, load_scene_json, load_metric_scene):
        with pytest.raises(SceneFormatError, match="not a regular file"):
            load(path)


@pytest.mark.parametrize("kind", ["dev_zero", "fifo"])
def test_cli_score_refuses_a_non_regular_scene_in_one_line(kind, fifo, tmp_path):
    path = "/dev/zero" if kind == "dev_zero" else fifo
    code = textwrap.dedent(f"""
        import sys
        from navsim_drivedpo.cli.main import main
        sys.exit(main(["score", "--scene", {path!r}, "--candidates", {CANDS!r}, "--interval", "0.5",
                       "--out", {str(tmp_path / "o.npz")!r}]))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("drivedpo: error: ") and r.stderr.count("\n") == 1, r.stderr
    assert "not a regular file" in r.stderr and not os.path.exists(tmp_path / "o.npz")


def test_zero_bomb_member_is_refused_before_decompression(bomb):
    with pytest.raises(SceneFormatError, match="refused before decompressing") as e:
        load_scene(bomb)
    assert e.value.path == bomb


def test_zero_bomb_refused_under_a_memory_limit(bomb, tmp_path):
    """In a child capped at 1 GiB of address space: load_scene and `drivedpo score` refuse the 4 GB member
    (SceneFormatError / exit 2, one line); numpy's own npz reader on the same file runs out of memory."""
    code = textwrap.dedent(f"""
        import resource, sys
        import numpy as np
        from navsim_drivedpo.common.errors import SceneFormatError
        from navsim_drivedpo.scenes.io import load_scene
        from navsim_drivedpo.cli.main import main
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
        try:
            load_scene({bomb!r})
            print("NOT REFUSED"); sys.exit(1)
        except SceneFormatError:
            pass
        rc = main(["score", "--scene", {bomb!r}, "--candidates", {CANDS!r}, "--interval", "0.5",
                   "--out", {str(tmp_path / "o.npz")!r}])
        assert rc == 2, rc
        try:
            np.load({bomb!r})["map_coords"]
            print("plain numpy read it"); sys.exit(1)
        except MemoryError:
            print("ok")
    """)
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr
    assert r.stderr.count("\n") == 1 and "refused before decompressing" in r.stderr, r.stderr
    assert not os.path.exists(tmp_path / "o.npz")


def test_npy_header_inconsistent_with_the_zip_header_is_refused(scene_file, tmp_path):
    """A member whose zip header says 1 KB but whose npy header claims a 4 GB array (numpy would allocate the
    array from the npy header): refused by the header check, nothing allocated."""
    hdr = npy_header((500_000_000,), np.float64)
    raw = deflate_prefix_then_zeros(hdr, 4)  # 128 + 1 + 1032 bytes really present
    dst = str(tmp_path / "lie.scene.npz")
    write_zip(dst, [m for m in _members(scene_file) if m[0] != "obj_poses.npy"], "obj_poses.npy", raw)
    with pytest.raises(SceneFormatError, match="npy header claims shape") as e:
        load_scene(dst)
    assert e.value.field == "obj_poses"


def test_total_uncompressed_size_is_bounded(scene_file, tmp_path, monkeypatch):
    """The bound is on all members together, by their zip headers (here lowered below the scene's own size)."""
    import navsim_drivedpo.scenes.io as sio

    load_scene(scene_file)
    total = sum(i.file_size for i in zipfile.ZipFile(scene_file).infolist())
    assert total < MAX_SCENE_BYTES
    monkeypatch.setattr(sio, "MAX_SCENE_BYTES", total - 1)
    with pytest.raises(SceneFormatError, match="more than"):
        sio._read_npz(scene_file, sio.MAX_SCENE_BYTES)


@pytest.mark.parametrize(
    "name,reason",
    [
        ("evil.npy", "unknown member"),
        ("lidar_7.npy", "the header does not list it"),
        ("cam_9_cam_f0_image.npy", "the header does not list it"),
        ("header.txt", "unknown member"),
    ],
)
def test_unknown_members_are_refused(scene_file, tmp_path, name, reason):
    import io

    buf = io.BytesIO()
    np.save(buf, np.zeros((6, 3), np.float32))
    dst = str(tmp_path / "extra.scene.npz")
    with zipfile.ZipFile(dst, "w") as zf:
        for n, b in _members(scene_file) + [(name, buf.getvalue())]:
            zf.writestr(n, b)
    with pytest.raises(SceneFormatError, match=reason):
        load_scene(dst)


def test_object_arrays_and_duplicates_are_refused(scene_file, tmp_path):
    import io
    import warnings

    buf = io.BytesIO()
    np.save(buf, np.array([None, 1], dtype=object), allow_pickle=True)
    dst = str(tmp_path / "obj.scene.npz")
    with zipfile.ZipFile(dst, "w") as zf:
        for n, b in _members(scene_file):
            zf.writestr(n, buf.getvalue() if n == "obj_sizes.npy" else b)
    with pytest.raises(SceneFormatError, match="object arrays"):
        load_scene(dst)
    dup = str(tmp_path / "dup.scene.npz")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns about the duplicate name
        with zipfile.ZipFile(dup, "w") as zf:
            for n, b in _members(scene_file) + [_members(scene_file)[0]]:
                zf.writestr(n, b)
    with pytest.raises(SceneFormatError, match="duplicate member"):
        load_scene(dup)


def test_cli_scenes_export_json_refuses_the_bomb_in_one_line(bomb, tmp_path, capsys):
    assert main(["scenes", "export-json", bomb, "--out", str(tmp_path / "x.json")]) == 2
    _one_line(capsys, "map_coords", "refused before decompressing")


@pytest.mark.parametrize(
    "member,value,field",
    [("map_coords", 1e300, "map_coords"), ("obj_poses", -1e300, "obj_poses"), ("obj_sizes", 1e9, "obj_sizes")],
)
def test_out_of_range_values_in_a_scene_file_are_refused(scene_file, tmp_path, capsys, member, value, field):
    """1e300 coordinates in a .npz scene (finite, so the finiteness check passes): refused on load naming the
    member (was: GEOSException at score time), `drivedpo score` one line, exit 2."""
    import io

    dst = str(tmp_path / "big.scene.npz")
    with zipfile.ZipFile(dst, "w") as zf:
        for n, b in _members(scene_file):
            if n == member + ".npy":
                a = np.load(io.BytesIO(b))
                a.reshape(-1)[0] = value
                buf = io.BytesIO()
                np.save(buf, a)
                b = buf.getvalue()
            zf.writestr(n, b)
    with pytest.raises(SceneFormatError, match="beyond") as e:
        load_scene(dst)
    assert e.value.field == field
    rc = main(["score", "--scene", dst, "--candidates", CANDS, "--interval", "0.5", "--out", str(tmp_path / "o.npz")])
    assert rc == 2
    _one_line(capsys, field, "beyond")
