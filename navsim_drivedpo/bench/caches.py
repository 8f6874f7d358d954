"""Cache build throughput benchmark (for ``make bench``): anchor·scenes per second.

>>> bench_build("demo_output/scenes", "../shared/data/navtrain_vocab_8192.npy", workers=2)
>>> bench_cache("../shared/data/navtrain_vocab_8192.npy", scenes=12)   # ``drivedpo bench cache``

``score_fn``: the scorer object the build scores with (``scoring.scorer.Scorer``; None: the builder's default,
our v1.1 ``PDM_SCORER``; the build reads its ``version`` and ``metric_set``), or what
``caches.scorers.resolve_scorer`` accepts: pass the tests' ``"fault_injection:fake_score_candidates"``
(``tests/fault_injection.py``, with ``tests/`` on ``PYTHONPATH``) to measure the cache machinery alone (scene
loading, packing, writing) with the FAKE scorer.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from typing import Any, Dict, Optional

from ..caches.builder import build_cache
from ..caches.format import as_anchors


def bench_build(
    scenes_dir: str,
    anchors: Any,
    workers: int = 1,
    score_fn: Any = None,
    shard_size: int = 64,
    out_dir: Optional[str] = None,
    keep: bool = False,
    progress: bool = False,
) -> Dict[str, Any]:
    """Build a fresh cache of ``anchors`` (path / array) over ``scenes_dir`` with ``workers`` processes and print
    ``anchor-scenes/s``. Builds into a temporary directory (removed unless ``keep``). Returns the figures."""
    a = as_anchors(anchors)
    tmp = out_dir or tempfile.mkdtemp(prefix="drivedpo-cache-bench-")
    target = os.path.join(tmp, "cache")
    if os.path.exists(target):
        shutil.rmtree(target)
    try:
        r = build_cache(
            target,
            a,
            scenes_dir=scenes_dir,
            workers=workers,
            score_fn=score_fn,
            shard_size=shard_size,
            progress=progress,
        )
    finally:
        if not keep and out_dir is None:
            shutil.rmtree(tmp, ignore_errors=True)
    out = {
        "scenes": r.num_scenes,
        "anchors": r.num_anchors,
        "workers": workers,
        "seconds": r.seconds,
        "anchor_scenes_per_s": r.anchor_scenes_per_s,
        "scenes_per_s": r.num_scenes / r.seconds if r.seconds else None,
        "scorer_version": r.scorer_version,
        "failed": len(r.failed),
        "cpu_seconds": r.cpu_seconds,
        "first_result_s": r.first_result_s,
        "steady_scenes_per_s": r.steady_scenes_per_s,
    }
    cpu = ""
    if r.cpu_seconds:
        cpu = (
            f", cpu {r.cpu_seconds:.2f} s ({r.cpu_seconds / r.num_scenes:.3f} s/scene, "
            f"{r.cpu_seconds / (r.seconds * workers):.0%} of {workers} core(s) over the wall time)"
        )
    steady = ""
    if r.first_result_s is not None:
        steady = f"; first result after {r.first_result_s:.2f} s, then {r.steady_scenes_per_s:.2f} scenes/s"
    print(
        f"cache build bench: {r.num_scenes} scenes x {r.num_anchors} anchors, {workers} worker(s), scorer "
        f"{r.scorer_version}: "
        f"{r.seconds:.2f} s wall{cpu}, {out['anchor_scenes_per_s']:,.0f} anchor-scenes/s "
        f"({out['scenes_per_s']:.1f} scenes/s){steady}" + (f", {len(r.failed)} failed" if r.failed else "")
    )
    return out


def bench_cache(anchors: Any = None, scenes: int = 12, workers=(1, 2), seed: int = 11) -> list:
    """``drivedpo bench cache``: a fresh synthetic suite of ``scenes`` scenes, one cache build per worker count,
    each with its wall and CPU seconds (the scoring processes': :attr:`..caches.builder.BuildReport.cpu_seconds`),
    then the wall speedup and parallel efficiency (speedup / worker ratio) of each against the first.
    ``anchors`` (path / array) defaults to the package's default vocabulary. Returns the figures of each build."""
    from ..anchors.vocabulary import resolve_vocabulary_path
    from ..synthetic.generator import generate_suite

    if anchors is None or isinstance(anchors, (str, os.PathLike)):
        anchors = resolve_vocabulary_path(anchors)
    with tempfile.TemporaryDirectory(prefix="drivedpo-cache-bench-scenes-") as d:
        generate_suite(d, scenes, seed=seed, progress=False)
        print(f"cache build bench: load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (shared: noisy)")
        rows = [bench_build(d, anchors, workers=w) for w in workers]
    base = rows[0]
    for r in rows[1:]:
        ratio = base["workers"] / r["workers"]
        speedup = base["seconds"] / r["seconds"]
        steady = r["steady_scenes_per_s"] / base["steady_scenes_per_s"]
        cpu = ""
        if base["cpu_seconds"] and r["cpu_seconds"]:
            cpu = f"; cpu {r['cpu_seconds'] / base['cpu_seconds']:.2f}x the {base['workers']}-worker build's"
        print(
            f"  {r['workers']} vs {base['workers']} worker(s): wall speedup {speedup:.2f}x (parallel efficiency "
            f"{speedup * ratio:.0%}), steady state after the first result {steady:.2f}x ({steady * ratio:.0%})"
            f"{cpu}; load average now {os.getloadavg()[0]:.2f}"
        )
    return rows
