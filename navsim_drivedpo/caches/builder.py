"""Build a per-anchor PDMS cache: score every anchor of a vocabulary on every scene, pack, shard, index.

Work unit = one scene (a worker loads the scene and scores all N anchors in one scorer call); the parent
process alone writes files. Shard assignment is fixed by the plan (tokens sorted, chunks of ``shard_size``),
so the bytes on disk do not depend on the worker count, on the completion order or on interruptions.

Crash safety: a shard is written to a temporary file, fsynced and ``os.replace``d into place, and only then
recorded in ``index.json`` (itself replaced atomically). A killed build therefore leaves at worst an unrecorded
shard, which the next run rebuilds; shards with failed scenes are retried on every run. See docs/cache_format.md.

The parts: :mod:`.scorers` (the scorer and one scene's packed row), :mod:`.sources` (scene files or a NAVSIM
metric cache), :mod:`.workers` (the scoring processes' side), :mod:`.runners` (in this process, a process pool
or Ray), :mod:`.writer` (the directory: resume, integrity, atomic commits); this module plans and drives a run.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Dict, Iterator, List, Optional, Tuple

from .format import DEFAULT_SHARD_SIZE, Anchors, CacheError, as_anchors, make_header, plan_shards
from .runners import run_pool, run_ray, run_serial
from .scorers import V2_SCORER, resolve_scorer
from .sources import SceneSource, navsim_metric_cache_source, scene_dir_source
from .workers import SceneResult, WorkerContext
from .writer import CacheWriter

__all__ = ["BuildReport", "build_cache", "resolve_scorer"]


@dataclass
class BuildReport:
    """What a build run did. ``failed``: token -> reason for every failed scene in the cache after this run."""

    out_dir: str
    num_scenes: int
    num_anchors: int
    num_shards: int
    scorer_version: str
    resumed: bool = False
    shards_skipped: int = 0
    shards_built: int = 0
    #: recorded shards rescored because a scene file changed since (or they record no scene hashes)
    shards_stale: int = 0
    #: recorded shards rebuilt because their file was missing, truncated or failed its sha256
    shards_damaged: int = 0
    scenes_scored: int = 0
    seconds: float = 0.0
    failed: Dict[str, str] = field(default_factory=dict)
    #: CPU seconds of the scoring processes: this process with one worker, the sum over the workers (start-up
    #: included) with ``workers`` > 1; None on Ray (not measured)
    cpu_seconds: Optional[float] = None
    #: seconds from the start of the run to its first scene result (worker start-up plus one scene)
    first_result_s: Optional[float] = None
    #: seconds from the first scene result to the last (the steady state, without start-up)
    steady_seconds: Optional[float] = None

    @property
    def steady_scenes_per_s(self) -> float:
        """Scenes per second after the first result: (scored - 1) / steady_seconds (start-up excluded)."""
        if not self.steady_seconds or self.scenes_scored < 2:
            return float("nan")
        return (self.scenes_scored - 1) / self.steady_seconds

    @property
    def anchor_scenes_per_s(self) -> float:
        """Scored (anchor, scene) pairs per second in this run."""
        return self.scenes_scored * self.num_anchors / self.seconds if self.seconds > 0 else float("nan")

    @property
    def ok(self) -> bool:
        return not self.failed


def build_cache(
    out_dir: str,
    anchors: Any,
    *,
    scenes_dir: Optional[str] = None,
    navsim_metric_cache: Optional[str] = None,
    source: Optional[SceneSource] = None,
    workers: int = 1,
    ray: bool = False,
    ray_address: Optional[str] = None,
    shard_size: int = DEFAULT_SHARD_SIZE,
    score_fn: Any = None,
    scorer_version: Optional[str] = None,
    start_method: Optional[str] = None,
    progress: bool = True,
    metric_set: Any = None,
) -> BuildReport:
    """Build (or resume) the per-anchor PDMS cache of ``anchors`` over a scene set into ``out_dir``.

    anchors: path of an (N, 40|8, 3) ``.npy``, an array or :class:`Anchors`; interval 0.1 s (40 poses) or 0.5 s (8).
    Exactly one of scenes_dir (our ``*.scene.npz``), navsim_metric_cache (NAVSIM v1.1 metric cache via the adapter)
    or source. workers: local processes (1 = in this process); ray: run on Ray (``ray_address`` or
    ``ray.init()`` defaults; an already initialised Ray is used as is). score_fn: see :func:`resolve_scorer`
    (default: our PDM scorer, imported lazily). Returns a :class:`BuildReport`; failed scenes are in
    ``report.failed`` (and in ``index.json``), never raised. Raises :class:`CacheError` for unusable inputs or a
    cache built with another vocabulary / scorer / scene set. metric_set: ``v1.1`` (default) or ``v2`` (NAVSIM v2
    one-stage sub-scores; default scorer :data:`V2_SCORER`); the scorer must produce that set.
    """
    t0 = time.perf_counter()
    a: Anchors = as_anchors(anchors)
    n_src = sum(x is not None for x in (scenes_dir, navsim_metric_cache, source))
    if n_src != 1:
        raise CacheError("give exactly one scene source: --scenes DIR or --navsim-metric-cache DIR")
    if workers < 1:
        raise CacheError(f"--workers must be >= 1, got {workers}")
    if source is None:
        source = (
            scene_dir_source(scenes_dir) if scenes_dir is not None else navsim_metric_cache_source(navsim_metric_cache)
        )
    version, wanted, score_fn = _resolve_for_build(score_fn, scorer_version, metric_set)
    if callable(score_fn) and workers > 1 and not ray:
        _check_picklable(score_fn)
    plan = plan_shards(source.tasks.keys(), shard_size)
    tokens = [t for chunk in plan for t in chunk]
    header = make_header(a, version, tokens, shard_size, source.kind, metric_set=wanted)
    run = _Run(score_fn, workers, ray, ray_address, start_method)
    with CacheWriter(out_dir, header, plan, source.hashes(tokens)) as writer:
        return _build_into(writer, a, source, plan, tokens, version, run, progress, t0)


def _resolve_for_build(score_fn: Any, scorer_version: Optional[str], metric_set: Any) -> Tuple[str, str, Any]:
    """(the version recorded in the header, the metric set's name, the scorer spec the workers resolve): the
    scorer must produce the asked metric set; v2 without a scorer = :data:`V2_SCORER` (by name)."""
    from ..scoring.metric_sets import get_metric_set

    scorer = resolve_scorer(score_fn, require_version=scorer_version is None, metric_set=metric_set)
    version = str(scorer_version) if scorer_version is not None else scorer.version
    try:
        wanted = get_metric_set(metric_set).name
    except ValueError as e:
        raise CacheError(f"--metric-set: {e}") from None
    if scorer.metric_set != wanted:
        raise CacheError(f"--metric-set {wanted}: the scorer {scorer!r} produces the {scorer.metric_set} metric set")
    if score_fn is None and wanted != "v1.1":
        score_fn = V2_SCORER
    return version, wanted, score_fn


def _check_picklable(score_fn: Any) -> None:
    import pickle

    try:
        pickle.dumps(score_fn)
    except Exception:
        raise CacheError(
            f"score function {score_fn!r} cannot be sent to worker processes (not importable by name); "
            f"define it at module level and pass it, or pass 'module:function'"
        ) from None


@dataclass(frozen=True)
class _Run:
    """How a build scores: the scorer spec the scoring processes resolve, and where they run."""

    scorer_spec: Any
    workers: int
    ray: bool
    ray_address: Optional[str]
    start_method: Optional[str]

    def results(
        self, source: SceneSource, a: Anchors, tasks: List[Tuple[str, Any]], worker_cpu: Dict[int, float]
    ) -> Iterator[SceneResult]:
        """The scene results of ``tasks`` (``worker_cpu`` filled by a process pool: pid -> CPU seconds)."""
        if self.ray:
            return run_ray(self.ray_address, self.workers, source.spec, self.scorer_spec, a.poses, a.interval_s, tasks)
        if self.workers == 1:
            return run_serial(WorkerContext(source.spec, self.scorer_spec, a.poses, a.interval_s), tasks)
        init = (source.spec, self.scorer_spec, a.poses, a.interval_s, os.getpid())
        return run_pool(self.workers, self.start_method, init, tasks, worker_cpu)


def _build_into(
    writer: CacheWriter,
    a: Anchors,
    source: SceneSource,
    plan: List[List[str]],
    tokens: List[str],
    version: str,
    run: _Run,
    progress: bool,
    t0: float,
) -> BuildReport:
    pending = writer.pending()
    report = BuildReport(
        writer.dir,
        len(tokens),
        a.num,
        len(plan),
        version,
        resumed=writer.resumed,
        shards_skipped=len(plan) - len(pending),
        shards_stale=len(writer.stale()),
        shards_damaged=len(writer.damaged()),
    )
    tasks = [(t, source.tasks[t]) for sid in pending for t in plan[sid]]
    cpu0 = time.process_time()
    worker_cpu: Dict[int, float] = {}
    first_last = None
    if tasks:
        results = run.results(source, a, tasks, worker_cpu)
        first_last = _write_results(results, writer, plan, pending, report, len(tokens) - len(tasks), progress)
    report.failed = writer.failed()
    report.seconds = time.perf_counter() - t0
    if first_last is not None:
        report.first_result_s = first_last[0] - t0
        report.steady_seconds = first_last[1] - first_last[0]
    if not run.ray:
        report.cpu_seconds = sum(worker_cpu.values()) if run.workers > 1 else time.process_time() - cpu0
    return report


def _write_results(
    results: Iterator[SceneResult],
    writer: CacheWriter,
    plan: List[List[str]],
    pending: List[int],
    report: BuildReport,
    done_before: int,
    progress: bool,
) -> Optional[Tuple[float, float]]:
    """Collect the scene results shard by shard and commit each shard once all its scenes are in (counted in
    ``report``), with a progress bar on stderr; returns the perf-counter times of the first and the last result
    (None without results)."""
    from tqdm import tqdm

    shard_of = {t: sid for sid in pending for t in plan[sid]}
    buffers: Dict[int, Dict[str, Tuple[Optional[bytes], Optional[str]]]] = {sid: {} for sid in pending}
    bar = tqdm(
        total=report.num_scenes,
        initial=done_before,
        unit="scene",
        desc="cache build",
        disable=not progress,
        dynamic_ncols=True,
        smoothing=0.05,
        file=sys.stderr,
    )
    t_first = t_last = None
    n_failed = 0
    try:
        for token, row, reason in results:
            t_last = time.perf_counter()
            t_first = t_last if t_first is None else t_first
            sid = shard_of[token]
            buffers[sid][token] = (row, reason)
            report.scenes_scored += 1
            n_failed += row is None
            bar.update(1)
            if n_failed:
                bar.set_postfix(failed=n_failed, refresh=False)
            if len(buffers[sid]) == len(plan[sid]):
                writer.commit(sid, buffers.pop(sid))
                report.shards_built += 1
    finally:
        bar.close()
        close = getattr(results, "close", None)
        if close:
            close()
    return None if t_first is None else (t_first, t_last)
