"""The driver side of a cache build: scene results from this process, a local process pool or Ray, each as an
iterator of :data:`.workers.SceneResult` in completion order (the parent turns them into shards; the bytes on disk
do not depend on the order)."""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Any, Dict, Iterator, List, Optional, Sequence, Tuple

from .format import CacheError
from .workers import SceneResult, WorkerContext, init_worker, is_our_scorer, ray_task, worker_task


def run_serial(ctx: WorkerContext, tasks: Sequence[Tuple[str, Any]]) -> Iterator[SceneResult]:
    """Results of ``tasks`` scored in this process, in order."""
    for token, loc in tasks:
        yield ctx.run(token, loc)


def _default_start_method() -> str:
    import multiprocessing as mp

    return "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


#: thread-count variables of the BLAS / OpenMP runtimes, set to 1 for the pool's workers (unless already set)
WORKER_BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
#: forkserver preload for our scorer: the server imports it once, which warms the server up
#: (:mod:`.forkserver_preload`), and every worker is forked with the scorer and its kernels in memory
SCORER_PRELOAD = "navsim_drivedpo.caches.forkserver_preload"


def run_pool(
    workers: int,
    start_method: Optional[str],
    init_args: Tuple,
    tasks: Sequence[Tuple[str, Any]],
    cpu: Optional[Dict[int, float]] = None,
) -> Iterator[SceneResult]:
    """Results of ``tasks`` from ``workers`` processes (at most 4 tasks in flight per worker: each task is a
    (token, locator) pair, the anchors travel once per worker in the initializer). ``cpu``: filled with each
    worker's CPU seconds (pid -> seconds, start-up included). With the forkserver start method and our
    scorer, the server preloads :data:`SCORER_PRELOAD` so that no worker pays the imports and the kernel
    loading itself (each worker's initializer finds the warm-up done, :func:`.workers.init_worker`)."""
    import multiprocessing as mp

    method = start_method or _default_start_method()
    ctx = mp.get_context(method)
    if method == "forkserver" and is_our_scorer(init_args[1]):
        # takes effect when this process starts its forkserver (the first pool); '__main__' is the default
        ctx.set_forkserver_preload(["__main__", SCORER_PRELOAD])
    cpu = {} if cpu is None else cpu
    with _single_threaded_blas():
        yield from _pool_results(workers, ctx, init_args, tasks, cpu)


def _pool_results(
    workers: int, ctx: Any, init_args: Tuple, tasks: Sequence[Tuple[str, Any]], cpu: Dict[int, float]
) -> Iterator[SceneResult]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker, initargs=init_args)
    window = 4 * workers
    it = iter(tasks)
    inflight = set()
    try:
        for token, loc in it:
            inflight.add(ex.submit(worker_task, token, loc))
            if len(inflight) >= window:
                break
        while inflight:
            done, inflight = wait(inflight, return_when=FIRST_COMPLETED)
            for f in done:
                res, (pid, seconds) = f.result()
                cpu[pid] = max(cpu.get(pid, 0.0), seconds)
                nxt = next(it, None)
                if nxt is not None:
                    inflight.add(ex.submit(worker_task, *nxt))
                yield res
    except (BrokenProcessPool, BrokenPipeError, EOFError) as e:
        raise CacheError(
            f"a worker process died or could not start ({type(e).__name__}: {e}); the shards committed so far "
            f"are kept: rerun the same command to resume"
        ) from None
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


@contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """The workers parallelise over scenes: each runs BLAS on one thread (N workers x all-core BLAS thread pools
    oversubscribe the cores), unless the caller set the variables; the environment is the workers' (and the
    forkserver's) at their start, and this process's own BLAS is loaded already. Restored on exit."""
    saved = {v: os.environ.get(v) for v in WORKER_BLAS_VARS}
    for v in WORKER_BLAS_VARS:
        os.environ.setdefault(v, "1")
    try:
        yield
    finally:
        for v, val in saved.items():
            if val is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = val


def run_ray(
    address: Optional[str], workers: int, source_spec, scorer_spec, poses, interval_s, tasks: Sequence[Tuple[str, Any]]
) -> Iterator[SceneResult]:
    try:
        import ray
    except ImportError:
        raise CacheError("--ray needs the optional extra 'ray' (pip install 'navsim-drivedpo[ray]')") from None
    started = False
    if not ray.is_initialized():
        kw: Dict[str, Any] = {"logging_level": "WARNING", "log_to_driver": False}
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(include_dashboard=False, **kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(ray_task)
        poses_ref = ray.put(poses)
        window = max(4, 2 * int(ray.cluster_resources().get("CPU", workers or 1)))
        it = iter(tasks)
        refs: List[Any] = []
        for token, loc in it:
            refs.append(remote.remote(source_spec, scorer_spec, poses_ref, interval_s, token, loc))
            if len(refs) >= window:
                break
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            for r in done:
                try:
                    yield ray.get(r)
                except ray.exceptions.RayError as e:
                    raise CacheError(
                        f"a Ray task failed outside the scorer ({type(e).__name__}); the shards committed so far "
                        f"are kept: rerun to resume"
                    ) from None
                nxt = next(it, None)
                if nxt is not None:
                    refs.append(remote.remote(source_spec, scorer_spec, poses_ref, interval_s, *nxt))
    finally:
        if started:
            ray.shutdown()
