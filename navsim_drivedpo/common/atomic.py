"""Atomic file writes, the one home for them: write a temporary file in the target's directory, fsync it,
give it the mode a plain ``open`` would (``0o666 & ~umask``; ``mkstemp`` alone makes 0600), ``os.replace``
it onto the target and fsync the directory.

A reader never sees a half-written file, a crash leaves either the old file or the new one, and an exception
inside the write leaves no temporary file behind.

* :func:`atomic_open` -- ``with atomic_open(path, "wb") as fh: ...`` (``"w"`` for text);
* :func:`atomic_write_bytes` / :func:`atomic_write_text` / :func:`atomic_write_json`;
* :func:`atomic_save_npz` (``np.savez``) and :func:`atomic_write_with` (any ``writer(fh)``, e.g.
  ``lambda fh: torch.save(obj, fh)``);
* :func:`fsync_dir`, :func:`file_mode`;
* :func:`remove_temp_files` -- the temporary files an interrupted write left behind (a ``kill -9`` during a
  checkpoint save runs no cleanup), removed on the next start by the one writer of that folder.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from typing import IO, Any, Callable, Iterator, List

__all__ = [
    "TMP_PREFIX",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_save_npz",
    "atomic_write_with",
    "fsync_dir",
    "file_mode",
    "remove_temp_files",
]

#: prefix of the temporary files (a cache build / scan may recognise and remove leftovers by it)
TMP_PREFIX = ".tmp-"


def _read_umask() -> int:
    try:  # Linux: read it without changing it (os.umask(0) would race with other threads creating files)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    m = os.umask(0o022)
    os.umask(m)
    return m


def file_mode() -> int:
    """The mode ``open(path, "w")`` would give a new file under the current umask (0644 under umask 022)."""
    return 0o666 & ~_read_umask()


def fsync_dir(d: str) -> None:
    """fsync a directory so a rename in it is durable (best effort: silently skipped where unsupported)."""
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(path: str, mode: str = "wb") -> Iterator[IO]:
    """``with atomic_open(path, "wb") as fh: ...``: the file appears at ``path`` only when the block succeeds."""
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open: mode must be 'wb' or 'w', got {mode!r}")
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=TMP_PREFIX, suffix=os.path.splitext(path)[1])
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, file_mode())
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.filename is None and e.errno is not None:
            # a write / fsync failure (a real disk full: ENOSPC) carries no path: name the file being written
            raise OSError(e.errno, e.strerror or os.strerror(e.errno), path) from None
        raise
    fsync_dir(d)


def atomic_write_bytes(path: str, data: bytes) -> None:
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str, text: str) -> None:
    with atomic_open(path, "w") as fh:
        fh.write(text)


def atomic_write_json(path: str, obj: Any, **dumps_kwargs: Any) -> None:
    """``json.dump(obj, fh, **dumps_kwargs)`` atomically (serialised first: a failing ``dumps`` writes nothing)."""
    atomic_write_text(path, json.dumps(obj, **dumps_kwargs))


def atomic_write_with(path: str, writer: Callable[[IO[bytes]], Any]) -> None:
    """Call ``writer(fh)`` on a binary file handle (``torch.save(obj, fh)``, ``np.save(fh, a)``, ...) atomically."""
    with atomic_open(path, "wb") as fh:
        writer(fh)


def atomic_save_npz(path: str, **arrays: Any) -> None:
    """``np.savez(path, **arrays)`` atomically (``path`` is used as given: no ``.npz`` is appended)."""
    import numpy as np

    atomic_write_with(path, lambda fh: np.savez(fh, **arrays))


def remove_temp_files(directory: str) -> List[str]:
    """Remove the temporary files of interrupted atomic writes (names starting with :data:`TMP_PREFIX`) directly
    in ``directory``; returns their paths. Call it where no other writer is active (a locked run directory, a
    cache under its build lock): a live writer's temporary file would go too."""
    removed: List[str] = []
    try:
        names = os.listdir(directory)
    except OSError:
        return removed
    for n in sorted(names):
        p = os.path.join(directory, n)
        if n.startswith(TMP_PREFIX) and os.path.isfile(p) and not os.path.islink(p):
            try:
                os.unlink(p)
                removed.append(p)
            except OSError:
                pass
    return removed
