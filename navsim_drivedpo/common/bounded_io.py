"""Bounded reads of input files, the one home for them: only a regular file is read, and only up to a size.

:func:`read_regular_file` opens without blocking (a FIFO with no writer would otherwise hang ``open``), checks
with ``fstat`` that the file is a regular file (never a FIFO, ``/dev/zero``, a socket or a directory) no larger
than the caller's bound, and reads at most that many bytes. Callers: the scene file reader
(``scenes.io``), the scene JSON importer (``scenes.scene_json``), the candidate reader of ``drivedpo score``.
"""

from __future__ import annotations

import os
import stat
from typing import Callable, Optional

__all__ = ["read_regular_file", "check_regular_file", "check_npy_header", "load_npy"]


def _default_error(path: str) -> Callable[[str], Exception]:
    return lambda reason: ValueError(f"{path}: {reason}")


def check_regular_file(path: str, max_bytes: int, error: Optional[Callable[[str], Exception]] = None) -> int:
    """The size of ``path`` when it is a regular file of at most ``max_bytes``; ``error(reason)`` raised otherwise
    (default: ``ValueError('<path>: <reason>')``). Uses ``stat`` (follows symlinks), so nothing is opened."""
    fail = error or _default_error(path)
    try:
        st = os.stat(path)
    except OSError as e:
        raise fail(f"cannot read: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise fail("not a regular file (a FIFO, device, socket or directory is not read)")
    if st.st_size > max_bytes:
        raise fail(f"{st.st_size} bytes, more than the {max_bytes} such a file may have")
    return int(st.st_size)


def read_regular_file(path: str, max_bytes: int, error: Optional[Callable[[str], Exception]] = None) -> bytes:
    """The bytes of ``path`` when it is a regular file of at most ``max_bytes`` (checked with ``fstat`` on a
    non-blocking open: a FIFO never hangs, ``/dev/zero`` is never read); ``error(reason)`` raised otherwise
    (default: ``ValueError('<path>: <reason>')``)."""
    fail = error or _default_error(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise fail(f"cannot read: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise fail("not a regular file (a FIFO, device, socket or directory is not read)")
        if st.st_size > max_bytes:
            raise fail(f"{st.st_size} bytes, more than the {max_bytes} such a file may have")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        with os.fdopen(fd, "rb") as fh:
            fd = -1  # the file object owns it now
            data = fh.read(st.st_size + 1)  # (a read of n bytes allocates n: never the bound itself)
    except OSError as e:
        raise fail(f"cannot read: {e.strerror}") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > st.st_size:  # it grew while we read it
        raise fail("changed while it was read")
    return data


def check_npy_header(fh, total_size: int, error: Callable[[str], Exception]) -> tuple:
    """Read the ``.npy`` header at the start of ``fh`` (only the header: nothing else is decompressed or
    allocated) and check it against ``total_size``, the number of bytes the file or zip member really holds:
    an object dtype is refused (it would need pickle), and the array the header claims must fill the rest
    exactly -- numpy allocates an array from the header's shape before reading its data, so a 100-byte file
    claiming a (10**10,) array is refused here. Returns ``(shape, dtype)``; ``error(reason)`` raised otherwise."""
    import numpy as np

    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, _, dtype = fmt.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, _, dtype = fmt.read_array_header_2_0(fh)
        else:
            raise ValueError(f"npy format version {version}")
        offset = fh.tell()
    except Exception as e:  # EOFError, ValueError, SyntaxError (a mangled header dict), zipfile.BadZipFile, ...
        raise error(f"corrupt or truncated npy header ({e})") from None
    if dtype.hasobject:
        raise error("object arrays are not read")
    n = dtype.itemsize
    for d in shape:
        n *= int(d)
    if offset + n != total_size:
        raise error(
            f"npy header claims shape {tuple(shape)} of {dtype} ({n} bytes), the file holds "
            f"{total_size - offset} bytes of data"
        )
    return tuple(shape), dtype


def load_npy(path: str, max_bytes: int, error: Callable[[str], Exception]):
    """One array from a ``.npy`` file, read boundedly: a regular file of at most ``max_bytes``
    (:func:`read_regular_file`), not empty, whose header matches its size (:func:`check_npy_header`), loaded
    without pickle; ``error(reason)`` raised otherwise."""
    import io

    import numpy as np

    raw = read_regular_file(path, max_bytes, error)
    if not raw:
        raise error("empty file")
    check_npy_header(io.BytesIO(raw), len(raw), error)
    try:
        return np.load(io.BytesIO(raw), allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise error(str(e)) from None
