"""The worker side of a cache build: what runs in the scoring process (this one with one worker, each pool or Ray
worker otherwise) to turn (token, locator) into a packed row. Workers only score; the parent writes every file."""

from __future__ import annotations

import os
import time
from typing import Any, Dict, Optional, Tuple

import numpy as np

from .scorers import resolve_scorer, score_scene
from .sources import SceneLoader

#: result of one scene: (token, packed row or None, failure reason or None)
SceneResult = Tuple[str, Optional[bytes], Optional[str]]


class WorkerContext:
    """Everything a worker needs to turn (token, locator) into a packed row."""

    def __init__(self, source_spec: Tuple, scorer_spec: Any, poses: np.ndarray, interval_s: float):
        self.load = SceneLoader(source_spec)
        self.scorer = resolve_scorer(scorer_spec, require_version=False)
        from ..scoring.allocator import keep_freed_memory

        keep_freed_memory()  # a scoring process of ours: freed chunk arrays stay mapped (opt-in, allocator.py)
        self.poses = poses
        self.interval_s = interval_s

    def run(self, token: str, locator: Any) -> SceneResult:
        try:
            metric = self.load(token, locator)
            return token, score_scene(metric, self.poses, self.interval_s, self.scorer), None
        except Exception as e:  # a failing scene is recorded, never fatal
            msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
            return token, None, f"{type(e).__name__}: {msg}" if msg else type(e).__name__


_WORKER_CTX: Optional[WorkerContext] = None


def is_our_scorer(scorer_spec: Any) -> bool:
    """Whether the spec names our scorer (None = the default, or a ``navsim_drivedpo.scoring`` name): the one the
    pool preloads and warms up."""
    return scorer_spec is None or (isinstance(scorer_spec, str) and scorer_spec.startswith("navsim_drivedpo.scoring"))


def init_worker(source_spec, scorer_spec, poses, interval_s, owner_pid=None) -> None:
    """The pool initializer: this worker's :class:`WorkerContext` (the anchors travel once per worker, here), and
    with our scorer the warm-up (:func:`.preload.warm_up_once`: its compiled kernels loaded before the first
    scene)."""
    global _WORKER_CTX
    from ..common.processes import die_with_parent

    die_with_parent(owner_pid)  # a killed build (kill -9 of the building process alone) leaves no workers behind
    _WORKER_CTX = WorkerContext(source_spec, scorer_spec, poses, interval_s)
    if is_our_scorer(scorer_spec):
        from .preload import warm_up_once

        warm_up_once()  # done already in a worker forked from the warmed forkserver (.forkserver_preload)


def worker_task(token: str, locator: Any) -> Tuple[SceneResult, Tuple[int, float]]:
    """The scene's result and (this worker's pid, its CPU seconds so far, start-up included)."""
    assert _WORKER_CTX is not None
    return _WORKER_CTX.run(token, locator), (os.getpid(), time.process_time())


_RAY_CTX: Dict[Any, WorkerContext] = {}


def ray_task(source_spec, scorer_spec, poses, interval_s, token, locator) -> SceneResult:
    """One scene on a Ray worker; the worker keeps one :class:`WorkerContext` per (source, scorer, anchors)."""
    key = (
        source_spec,
        scorer_spec
        if scorer_spec is None or isinstance(scorer_spec, str)
        else f"{getattr(scorer_spec, '__module__', '')}.{getattr(scorer_spec, '__qualname__', id(scorer_spec))}",
        poses.shape,
        float(interval_s),
    )
    ctx = _RAY_CTX.get(key)
    if ctx is None:
        ctx = _RAY_CTX[key] = WorkerContext(source_spec, scorer_spec, np.asarray(poses), interval_s)
    return ctx.run(token, locator)
