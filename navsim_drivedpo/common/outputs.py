"""Output-path checks: an output never destroys an input, and an existing output only with ``--force``.

:func:`check_output` is called by every command that writes one file (``score``, ``scenes import-json`` /
``export-json``, ``anchors build``, ``cache export-gtrs``, ``submit``) before any work is done; the rules per
command are in docs/cli.md ("Outputs and --force").
"""

from __future__ import annotations

import os
from typing import Iterable, Optional

from .errors import OutputRefusedError

__all__ = ["check_output", "check_output_dir", "same_file"]


def same_file(a: str, b: str) -> bool:
    """Whether ``a`` and ``b`` name the same file (symlinks and hard links included); False when either is missing."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_output(out: str, inputs: Iterable[Optional[str]] = (), force: bool = False, flag: str = "--out") -> None:
    """Refuse (:class:`OutputRefusedError`) an output ``out`` that is one of ``inputs`` (always, even with
    ``force``), that is a directory, or that exists while ``force`` is False."""
    for i in inputs:
        if i and same_file(out, i):
            raise OutputRefusedError(out, f"{flag} names an input of this command ({i}); it would be destroyed")
    if os.path.isdir(out):
        raise OutputRefusedError(out, f"{flag} is a directory; expected a file path")
    if os.path.lexists(out) and not force:
        raise OutputRefusedError(out, f"{flag} exists; pass --force to overwrite it")


def check_output_dir(
    out_dir: str,
    names: Iterable[str] = (),
    inputs: Iterable[Optional[str]] = (),
    force: bool = False,
    flag: str = "--out",
) -> None:
    """Refuse (:class:`OutputRefusedError`) an output directory that is one of ``inputs`` (always), that is a file,
    or that holds any of ``names`` (the files this command writes there: results of an earlier run) while
    ``force`` is False."""
    for i in inputs:
        if i and same_file(out_dir, i):
            raise OutputRefusedError(out_dir, f"{flag} names an input of this command ({i})")
    if os.path.lexists(out_dir) and not os.path.isdir(out_dir):
        raise OutputRefusedError(out_dir, f"{flag} exists and is not a directory")
    if force:
        return
    found = [n for n in names if os.path.lexists(os.path.join(out_dir, n))]
    if found:
        shown = ", ".join(found[:3]) + (f" and {len(found) - 3} more" if len(found) > 3 else "")
        raise OutputRefusedError(
            out_dir, f"{flag} holds results of an earlier run ({shown}); pass --force to replace them"
        )
