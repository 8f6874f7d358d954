"""Bounded reads (issue 15): the restricted unpickler refuses memory bombs before allocating, under RLIMIT_AS."""

from __future__ import annotations

import os
import pickle
import struct
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from navsim_drivedpo.common.safe_pickle import UnsafePickleError, builtin_globals, restricted_loads

ALLOWED = builtin_globals(["bytes", "bytearray", "list", "dict"]) | {
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
}

#: bytearray(3_000_000_000) in 30-odd bytes: GLOBAL builtins.bytearray, the int, TUPLE1, REDUCE
BYTEARRAY_BOMB = b"\x80\x04cbuiltins\nbytearray\n\x8a\x05\x00^\xd0\xb2\x00\x85R."
BYTES_BOMB = BYTEARRAY_BOMB.replace(b"bytearray", b"bytes")
#: BINBYTES8 / BYTEARRAY8 claiming 3 GB with none of it present
BINBYTES8_BOMB = b"\x80\x05\x8e" + struct.pack("<Q", 3_000_000_000) + b"abc."
BYTEARRAY8_BOMB = b"\x80\x05\x96" + struct.pack("<Q", 3_000_000_000) + b"abc."
NDARRAY_BOMB = b"\x80\x04cnumpy\nndarray\n\x8a\x05\x00^\xd0\xb2\x00\x85\x85R."


@pytest.mark.parametrize(
    "bomb",
    [BYTEARRAY_BOMB, BYTES_BOMB, BINBYTES8_BOMB, BYTEARRAY8_BOMB, NDARRAY_BOMB],
    ids=["bytearray", "bytes", "binbytes8", "bytearray8", "ndarray"],
)
def test_memory_bombs_are_refused(bomb):
    assert len(bomb) < 40
    with pytest.raises(UnsafePickleError):
        restricted_loads(bomb, ALLOWED)


def test_memory_bombs_refused_under_a_memory_limit(tmp_path):
    """In a child capped at 1 GiB of address space: refused with UnsafePickleError, not MemoryError."""
    bombs = tmp_path / "bombs.pkl"
    bombs.write_bytes(pickle.dumps([BYTEARRAY_BOMB, BYTES_BOMB, BINBYTES8_BOMB, BYTEARRAY8_BOMB, NDARRAY_BOMB]))
    code = textwrap.dedent(f"""
        import pickle, resource, sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_bounded_reads import ALLOWED
        from navsim_drivedpo.common.safe_pickle import UnsafePickleError, restricted_loads
        bombs = pickle.load(open({str(bombs)!r}, "rb"))
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
        for b in bombs:
            try:
                restricted_loads(b, ALLOWED)
            except UnsafePickleError:
                continue
            print("NOT REFUSED", b)
            sys.exit(1)
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr


def test_ordinary_data_still_loads():
    data = {"a": [b"xy", bytearray(b"z")], "arr": np.arange(12, dtype=np.float32).reshape(3, 4)}
    back = restricted_loads(pickle.dumps(data, protocol=4), ALLOWED | builtin_globals(["bytearray"]))
    assert back["a"] == [b"xy", bytearray(b"z")]
    np.testing.assert_array_equal(back["arr"], data["arr"])


def test_only_regular_files_are_read(tmp_path):
    from navsim_drivedpo.evaluation.safe_pickle import safe_load

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    fd = os.open(fifo, os.O_RDWR | os.O_NONBLOCK)  # a writer, so that opening for reading does not block
    try:
        with pytest.raises(UnsafePickleError, match="not a regular file"):
            safe_load(str(fifo))
    finally:
        os.close(fd)
    with pytest.raises(UnsafePickleError, match="not a regular file"):
        safe_load("/dev/zero")


def test_a_fifo_without_a_writer_and_dev_zero_never_hang(tmp_path):
    """`submit --check` (evaluation.safe_pickle.safe_load) and `cache import-gtrs` (caches.gtrs.restricted_load)
    on a FIFO nobody writes to (a plain open() would block forever) and on /dev/zero: refused at once, in a child
    with a timeout so that a regression fails instead of hanging the suite."""
    fifo = tmp_path / "fifo.pkl"
    os.mkfifo(fifo)
    code = textwrap.dedent(f"""
        from navsim_drivedpo.caches.gtrs import restricted_load
        from navsim_drivedpo.common.safe_pickle import UnsafePickleError
        from navsim_drivedpo.evaluation.safe_pickle import safe_load
        for load in (safe_load, restricted_load):
            for path in ({str(fifo)!r}, "/dev/zero"):
                try:
                    load(path)
                except UnsafePickleError as e:
                    assert "not a regular file" in str(e) and path in str(e), e
                else:
                    raise SystemExit("read " + path)
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr


def test_an_npy_whose_header_claims_gigabytes_is_refused(tmp_path, capsys):
    """An anchor vocabulary (or candidates) file of 150 bytes whose npy header claims an (10**9, 40, 3) float64
    array: numpy would allocate the 960 GB from the header; refused by the header check, one line, exit 2."""
    from navsim_drivedpo.caches.format import CacheError, load_anchors
    from navsim_drivedpo.cli.main import main

    lie = tmp_path / "lie.npy"
    hdr = b"{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000, 40, 3), }"
    lie.write_bytes(b"\x93NUMPY\x01\x00v\x00" + hdr.ljust(117) + b"\n" + bytes(24))
    with pytest.raises(CacheError, match="npy header claims shape"):
        load_anchors(str(lie))
    rc = main(["cache", "build", "--anchors", str(lie), "--out", str(tmp_path / "c"), "--scenes", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "npy header claims" in err, err
    assert not (tmp_path / "c").exists()
