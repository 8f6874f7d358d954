"""The warm-up of a scoring process: :func:`warm_up` scores a small synthetic scene, which loads the scorer's
compiled kernels (~20, from numba's disk cache) before the process's first real scene.

Importing this module imports the scorer and what the warm-up needs (numpy, shapely, the synthetic generator) and
does nothing else. The pool initializer (:func:`.workers.init_worker`) calls :func:`warm_up_once` in each worker
that runs our scorer. With the forkserver start method, the server has done it already: it preloads
:mod:`.forkserver_preload`, which makes the same call once, so every worker is forked with the kernels in memory
and its own call returns at once (measured: it saves each worker ~1.2 s of CPU, docs/cache_format.md). Without
numba the warm-up runs the numpy path. It lives in ``caches`` because the warm-up scene comes from ``synthetic``,
which ``scoring`` may not import.
"""

from __future__ import annotations

import sys
import time
from typing import Optional, Sequence

import numpy as np

from ..scoring.pdm_scorer import score_candidates
from ..simulation.backend import resolve_backend
from ..synthetic import generator

_done = False
_seconds: Optional[float] = None


def _warm_up_scene():
    """The warm-up's scene record (a seeded ``lead_braking`` draw, no sensors rendered) and its (128, 40, 3)
    straight-ahead candidates at 0..15 m/s, 0.1 s apart (ego frame)."""
    rng = np.random.default_rng(0)
    world = None
    while world is None:  # a family draw may be rejected (None)
        world = generator.FAMILIES["lead_braking"](rng)
    record = generator.world_to_record(world, "preload", "preload", rng, with_sensors=False)
    t = np.arange(1, 41) * 0.1
    speeds = np.linspace(0.0, 15.0, 128)[:, None]
    return record, np.stack([speeds * t, np.zeros((128, 40)), np.zeros((128, 40))], axis=-1)


def warm_up() -> float:
    """Score 128 straight-ahead candidates on a tiny synthetic scene (every kernel of the 8192-anchor path: the
    raster path needs >= 20,000 box points); returns the seconds it took."""
    t0 = time.perf_counter()
    record, cands = _warm_up_scene()
    score_candidates(record.metric, cands, 0.1, backend=resolve_backend())
    return time.perf_counter() - t0


#: what :func:`compile_all` scores: v1.1, v2 log replay, v2 reactive IDM traffic
ALL_SCORERS = (("v1.1", "non_reactive"), ("v2", "non_reactive"), ("v2", "reactive"))


def compile_all(scorers: Sequence = ALL_SCORERS) -> float:
    """Score 128 candidates of a tiny synthetic scene with every scorer in ``scorers`` ((metric set, traffic)
    pairs), which compiles every compiled kernel they use into numba's disk cache (beside the package's sources)
    when it is not there yet, and loads it otherwise; returns the seconds it took. ``make venv`` runs it once
    after the install (``python -m navsim_drivedpo.caches.preload``), so that the first scoring call of a test
    run, a demo or a cache build loads the kernels instead of compiling them."""
    from ..scoring.scene_scorer import SceneScorer

    t0 = time.perf_counter()
    record, cands = _warm_up_scene()
    for metric_set, traffic in scorers:
        lanes = {"lane_graph": record.lane_graph} if traffic == "reactive" else {}
        SceneScorer(record.metric, metric_set, traffic=traffic, **lanes).score(cands, 0.1)
    return time.perf_counter() - t0


def warm_up_once() -> Optional[float]:
    """:func:`warm_up`, once per process (a process forked from a warmed one inherits it: nothing to do); the
    seconds the warm-up took, None when it failed: a warm-up never breaks a pool, the first scene then loads the
    kernels."""
    global _done, _seconds
    if not _done:
        _done = True
        try:
            _seconds = warm_up()
        except Exception:
            _seconds = None
    return _seconds


if __name__ == "__main__":  # ``python -m navsim_drivedpo.caches.preload``: compile / load every kernel once
    seconds = compile_all()
    print(f"scorer kernels ready ({seconds:.1f} s)", file=sys.stderr)
