"""The one process pool of an ablation protocol (experiments/ablation.py, experiments/converged.py).

Every (variant, seed) run, scene chunk and feature chunk runs in a spawned worker with 1 torch thread; the pool is
spawned once per protocol run (every worker imports torch once) and shut down at its end. With ``workers <= 1``
there is no pool and every job runs in the calling process.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Iterator, List, Optional, Sequence

__all__ = ["executor", "process_pool", "current", "pmap", "chunks"]


def _init_worker(owner_pid: Optional[int] = None) -> None:
    from ..common.processes import die_with_parent

    # a killed ablate (its process alone, even kill -9) leaves no run training on behind it: an orphaned worker
    # would keep writing into the run folders that the next ablate resumes
    die_with_parent(owner_pid)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[v] = "1"
    import torch

    torch.set_num_threads(1)


def executor(workers: int) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes (1 torch thread each) that exit when this process dies."""
    import multiprocessing as mp

    return ProcessPoolExecutor(
        max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(os.getpid(),)
    )


_EX: Optional[ProcessPoolExecutor] = None  # the protocol run's one pool (None: run in this process)


def current() -> Optional[ProcessPoolExecutor]:
    """The pool of the protocol run in progress, or None (``workers <= 1``, or no run in progress)."""
    return _EX


@contextlib.contextmanager
def process_pool(workers: int) -> Iterator[Optional[ProcessPoolExecutor]]:
    """The protocol run's pool for the duration of the ``with`` block (none when ``workers <= 1``); shut down at
    its end, pending jobs cancelled."""
    global _EX
    if workers <= 1:
        yield None
        return
    _EX = executor(workers)
    try:
        yield _EX
    finally:
        _EX.shutdown(wait=True, cancel_futures=True)
        _EX = None


def pmap(fn, args: Sequence[tuple], workers: int) -> list:
    """``[fn(*a) for a in args]``, on the pool when there is one and more than one job."""
    if _EX is None or len(args) <= 1:
        return [fn(*a) for a in args]
    return list(_EX.map(fn, *zip(*args)))


def chunks(items: Sequence, k: int) -> List[list]:
    """``items`` dealt round-robin into at most ``k`` (>= 1) non-empty chunks."""
    k = max(1, min(k, len(items)))
    return [list(items[i::k]) for i in range(k)]
