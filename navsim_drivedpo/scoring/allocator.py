"""Keep freed memory mapped in scoring processes (glibc ``mallopt``), so the scorer's large per-chunk arrays do
not page-fault anew on every call.

Scoring one 8192-anchor chunk allocates and frees ~100 MB of arrays (states, boxes, membership bits,
filter products). glibc serves blocks above its mmap threshold with fresh ``mmap`` pages and unmaps them on
free, and trims the heap top above its trim threshold; either way the next chunk touches new pages, and
their first-touch page faults (kernel zeroing) cost more CPU than the compiled loops that fill them
(measured: simulation + boxes 67 ms -> 27 ms per 8192-anchor scene). :func:`keep_freed_memory` sets the mmap
threshold to glibc's maximum (32 MiB: every per-chunk array comes from the heap) and the trim threshold to
1 GiB, so freed blocks are reused without new faults. The process keeps its peak heap mapped instead of
returning it to the system after each chunk; the results are unchanged.

Opt-in, once per process: the cache builder's scoring processes (``caches.builder``) and the benchmarks call it;
the scorer itself never does (a NAVSIM training process that imports the scorer keeps its allocator settings).
A no-op where glibc's ``mallopt`` is not available (macOS, musl) and when ``$DRIVEDPO_MALLOC_TUNE`` is ``0``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 * 1024 * 1024  # glibc's upper limit (HEAP_MAX_SIZE / 2 on 64-bit)
TRIM_THRESHOLD = 1024 * 1024 * 1024
ENV_VAR = "DRIVEDPO_MALLOC_TUNE"

_state = {"done": False, "applied": False}


def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds once per process; True when they are set (now or before)."""
    if _state["done"]:
        return _state["applied"]
    _state["done"] = True
    if os.environ.get(ENV_VAR, "1").strip() == "0":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    ok = (mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1) and ok
    _state["applied"] = ok
    return ok
