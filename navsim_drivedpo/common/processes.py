"""Worker processes die with the process that started them, the one home for it.

:func:`die_with_parent` is called first thing in a worker process (the cache build's pool initializer, which
passes the pid of the building process). It starts a daemon thread that looks at that owner every
:data:`POLL_S` seconds and ends the worker with ``os._exit`` once the owner is gone -- also after ``kill -9``,
which runs no cleanup of its own. "Gone" on Linux: ``/proc/<pid>`` is missing, is a zombie, or has another
start time (the pid was reused); elsewhere ``os.kill(pid, 0)`` fails.

The owner is not always the worker's parent: with the ``forkserver`` start method the parent is the fork
server, and the fork server only exits when every process it served has (each holds its "alive" pipe), so
watching ``getppid()`` would wait forever. Why not ``prctl(PR_SET_PDEATHSIG)``: the kernel sends that signal
when the *thread* that created the child exits, and it is about the parent (the fork server) too.
"""

from __future__ import annotations

import os
import threading
from typing import Optional

__all__ = ["die_with_parent", "process_gone", "POLL_S"]

#: seconds between two looks at the owner (a worker outlives its killed owner by about this)
POLL_S = 0.25


def _proc_stat(pid: int) -> Optional[list]:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()  # fields after "(comm)": state, ppid, ...
    except (OSError, IndexError):
        return None


def _start_time(pid: int) -> Optional[str]:
    st = _proc_stat(pid)
    return st[19] if st is not None and len(st) > 19 else None  # field 22 (starttime), 0-based 19 after comm


def process_gone(pid: int, start_time: Optional[str] = None) -> bool:
    """Whether process ``pid`` (started at ``start_time``, as :func:`_start_time` reads it) no longer runs."""
    if os.path.isdir("/proc/self"):
        st = _proc_stat(pid)
        return st is None or st[0] in ("Z", "X") or (start_time is not None and st[19] != start_time)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def die_with_parent(owner_pid: Optional[int] = None, exit_code: int = 1) -> threading.Thread:
    """End this process (``os._exit(exit_code)``) as soon as ``owner_pid`` (default: the parent) is gone; call it
    in the child. Returns the watching (daemon) thread."""
    owner = os.getppid() if owner_pid is None else int(owner_pid)
    started = _start_time(owner)
    if process_gone(owner, started):
        os._exit(exit_code)

    def watch() -> None:
        tick = threading.Event()
        while not process_gone(owner, started):
            tick.wait(POLL_S)
        os._exit(exit_code)

    t = threading.Thread(target=watch, name="die-with-parent", daemon=True)
    t.start()
    return t
