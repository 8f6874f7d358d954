"""Threads that follow the cores a process is given (``os.sched_getaffinity``), not the machine's core count.

torch and the BLAS libraries size their thread pools from the machine's cores; a process pinned to fewer (a
``taskset``, a container's cpuset, a worker of ``cache build`` / ``ablate``) then runs more threads than cores and
each step waits for descheduled threads, far beyond what the load explains. :func:`use_cores` sets every pool to
the cores the process may run on (or to ``n``).

Even sized right, an OpenMP pool whose threads *spin* while they wait (the OpenMP runtime's default wait policy)
turns every small parallel region into a wait for a descheduled thread once other processes share the cores: a
2-thread distillation epoch of the demo's light model took about 4.5 times as long as a 1-thread one at load ~19
on 2 cores, and as long as the 1-thread one again with ``OMP_WAIT_POLICY=PASSIVE`` (figures in
docs/reports/2026-12-25-threads-under-load.md). :func:`prefer_passive_waits` sets that policy for the command line,
before torch loads its OpenMP runtime, unless the user chose one.
"""

from __future__ import annotations

import os
import sys
from typing import Optional

#: environment variables the BLAS / OpenMP runtimes read when they load (and child processes inherit)
BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
#: the OpenMP variable that says whether idle pool threads spin (ACTIVE) or sleep (PASSIVE) while they wait
WAIT_POLICY_VAR = "OMP_WAIT_POLICY"


def prefer_passive_waits() -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` (idle OpenMP threads sleep instead of spinning) for this process and its
    children, unless the variable is already set or torch is already imported (its OpenMP runtime reads the
    variable once, when it loads). Returns whether the policy was set."""
    if WAIT_POLICY_VAR in os.environ or "torch" in sys.modules:
        return False
    os.environ[WAIT_POLICY_VAR] = "PASSIVE"
    return True


def available_cores() -> int:
    """The number of cores this process may run on (its CPU affinity; ``os.cpu_count()`` where there is none)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def use_cores(n: Optional[int] = None) -> int:
    """Size this process's thread pools to ``n`` threads (default :func:`available_cores`): the BLAS variables
    (for libraries loaded later and for child processes), the pools of BLAS libraries already loaded
    (threadpoolctl, when installed) and torch's intra-op pool when torch is imported. Returns ``n``."""
    n = available_cores() if n is None else int(n)
    if n < 1:
        raise ValueError(f"threads: must be >= 1, got {n}")
    for v in BLAS_VARS:
        os.environ[v] = str(n)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(n)
    except ImportError:
        pass
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(n)
    return n
