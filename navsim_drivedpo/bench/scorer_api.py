"""``drivedpo bench api``: the library scorer's latency (docs/scorer_api.md), one core, v1.1 and v2.

Per scene and metric set: the context (``SceneScorer(...)``, map raster included), then batches of 64, 1,024 and
8,192 candidates drawn from the vocabulary (warm: the median CPU seconds of ``--repeat`` calls after one untimed
call); cold: a fresh interpreter (numba's kernels cached on disk) imports the package, builds the context and
scores 64 candidates twice: the first call's extra time over the second is the cold-start cost. With ``navsim``
(a NAVSIM v1.1 checkout, ``navsim_timing`` its timing script, ``navsim_python`` an interpreter that imports it)
NAVSIM v1.1's per-candidate ``pdm_score`` is timed on the first scene in the same run and the ratio to the v1.1
scorer's per-candidate time at the largest size printed; with ``navsim_v2`` (a NAVSIM v2.2 checkout, the same
interpreter and nuPlan) NAVSIM v2.2's EPDMS ``pdm_score`` likewise against the v2 scorer (the scene needs its
``navsim_v2`` block). The scorers are objects (``scoring.scorer.Scorer``; default ``PDM_SCORER`` and
``EPDM_SCORER``); each row is labelled with its ``metric_set`` and ``version``.
Targets: context <= 20 ms, 64 <= 5 ms, 1,024 <= 30 ms, cold <= 0.2 s beyond warm; bulk >= 2,000x NAVSIM.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

TARGETS_S = {"context": 0.020, 64: 0.005, 1024: 0.030}
TARGET_COLD_EXTRA_S = 0.2
TARGET_NAVSIM_RATIO = 2000.0
SIZES = (64, 1024, 8192)

_COLD = """
import json, sys, time
t0 = time.perf_counter(); c0 = time.process_time()
import numpy as np
from navsim_drivedpo.scoring.scene_scorer import SceneScorer
t1 = time.perf_counter(); c1 = time.process_time()
cands = np.load(sys.argv[2])
s = SceneScorer.from_file(sys.argv[1], sys.argv[3])
s.score(cands, float(sys.argv[4]))
t2 = time.perf_counter(); c2 = time.process_time()
s = SceneScorer.from_file(sys.argv[1], sys.argv[3])
s.score(cands, float(sys.argv[4]))
t3 = time.perf_counter(); c3 = time.process_time()
print(json.dumps({"import_s": t1 - t0, "first_s": t2 - t1, "warm_s": t3 - t2,
                  "import_cpu": c1 - c0, "first_cpu": c2 - c1, "warm_cpu": c3 - c2}))
"""


def _median_cpu(fn, repeat: int) -> float:
    fn()  # untimed: the raster, kernels and allocator pages of this shape
    times = []
    for _ in range(max(1, repeat)):
        c = time.process_time()
        fn()
        times.append(time.process_time() - c)
    return float(np.median(times))


def _cold(scene_file: str, cands_file: str, metric_set: str, interval: float) -> Dict[str, float]:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", _COLD, scene_file, cands_file, metric_set, str(interval)],
        capture_output=True,
        text=True,
        env=env,
    )
    if out.returncode != 0:
        raise RuntimeError(f"cold-start child failed: {out.stderr.strip()[-500:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def run_scorer_api_bench(
    scene_files: Sequence[str],
    anchors: np.ndarray,
    interval: float = 0.1,
    scorers: Optional[Sequence[Any]] = None,
    sizes: Sequence[int] = SIZES,
    repeat: int = 5,
    cold: bool = True,
    navsim: Optional[str] = None,
    nuplan: Optional[str] = None,
    navsim_python: Optional[str] = None,
    navsim_timing: Optional[str] = None,
    navsim_sample: int = 20,
    seed: int = 0,
    navsim_v2: Optional[str] = None,
) -> List[Dict[str, float]]:
    """Print the latency table and return its rows (one per scene and scorer; seconds of CPU time).

    scorers: scorer objects that :class:`~navsim_drivedpo.scoring.scene_scorer.SceneScorer` builds for their
    ``metric_set`` (default: NAVSIM v1.1's and v2.2's log-replay scorers)."""
    if scorers is None:
        from ..scoring.pdm_scorer import PDM_SCORER
        from ..scoring.v2 import EPDM_SCORER

        scorers = (PDM_SCORER, EPDM_SCORER)
    navsims = {"v1.1": navsim, "v2": navsim_v2} if navsim_timing else {}
    with tempfile.TemporaryDirectory(prefix="drivedpo-bench-api-") as tmp:
        return _run(
            scene_files,
            anchors,
            interval,
            scorers,
            sizes,
            repeat,
            cold,
            seed,
            tmp,
            navsims,
            nuplan,
            navsim_python,
            navsim_timing,
            navsim_sample,
        )


def _run(
    scene_files,
    anchors,
    interval,
    scorers,
    sizes,
    repeat,
    cold,
    seed,
    tmp,
    navsims,
    nuplan,
    navsim_python,
    navsim_timing,
    navsim_sample,
) -> List[Dict[str, float]]:
    from ..scoring.allocator import keep_freed_memory
    from ..scoring.scene_scorer import SceneScorer

    keep_freed_memory()  # what the cache workers do (opt-in; see scoring/allocator.py)
    rng = np.random.default_rng(seed)
    draws = {n: anchors[rng.choice(len(anchors), n, replace=n > len(anchors))] for n in sizes}
    rows: List[Dict[str, float]] = []
    cands64 = os.path.join(tmp, "c64.npy")
    np.save(cands64, draws[min(sizes)])
    header = f"{'scene':28s} {'set':5s} {'context':>9s}" + "".join(f" {n:>9d}" for n in sizes) + "  cold extra"
    print(f"scorer API, one core, CPU ms per call (median of {repeat}); cold = first call in a fresh process")
    print(header)
    for path in scene_files:
        name = os.path.basename(path).split(".")[0]
        for scorer in scorers:
            ms = scorer.metric_set
            row: Dict[str, Any] = {}
            row["context"] = _median_cpu(lambda: SceneScorer.from_file(path, ms), repeat)
            s = SceneScorer.from_file(path, ms)
            if s.scorer is not scorer:
                raise ValueError(f"scorers: {scorer!r} is not the scorer SceneScorer builds for {ms!r} ({s.scorer!r})")
            for n in sizes:
                row[n] = _median_cpu(lambda: s.score(draws[n], interval), repeat)
            if cold:
                c = _cold(path, cands64, ms, interval)
                row["cold_extra"] = c["first_s"] - c["warm_s"]
                row["cold_extra_cpu"] = c["first_cpu"] - c["warm_cpu"]
                row["cold_import"] = c["import_s"]
            rows.append({"scene": name, "metric_set": ms, "version": scorer.version, **row})
            cells = "".join(f" {row[n] * 1e3:9.1f}" for n in sizes)
            extra = ""
            if cold:
                extra = f"  {row['cold_extra']:.3f} s wall, {row['cold_extra_cpu']:.3f} s CPU"
                extra += f" (import {row['cold_import']:.2f} s)"
            print(f"{name:28s} {ms:5s} {row['context'] * 1e3:9.1f}{cells}{extra}")
    _print_targets(rows, sizes)
    for version, checkout in navsims.items():
        if checkout and scene_files:
            _navsim_ratio(
                scene_files[0],
                draws[max(sizes)],
                rows,
                version,
                checkout,
                nuplan,
                navsim_python,
                navsim_timing,
                navsim_sample,
                tmp,
            )
    return rows


def _print_targets(rows: List[Dict[str, float]], sizes: Sequence[int]) -> None:
    checks = []
    for key, limit in TARGETS_S.items():
        if key == "context" or key in sizes:
            worst = max(r[key] for r in rows)
            label = "context" if key == "context" else f"{key} candidates"
            checks.append(
                f"{label} <= {limit * 1e3:.0f} ms: {'met' if worst <= limit else 'NOT met'} (worst {worst * 1e3:.1f})"
            )
    colds = [r["cold_extra_cpu"] for r in rows if "cold_extra_cpu" in r]
    if colds:
        ok = max(colds) <= TARGET_COLD_EXTRA_S
        checks.append(
            f"cold <= {TARGET_COLD_EXTRA_S} s beyond warm: {'met' if ok else 'NOT met'} (worst {max(colds):.3f} s)"
        )
    print("targets: " + "; ".join(checks))


#: the label of NAVSIM's release whose scorer a metric set reproduces
NAVSIM_RELEASE = {"v1.1": "NAVSIM v1.1", "v2": "NAVSIM v2.2"}


def _navsim_ratio(scene, cands, rows, metric_set, navsim, nuplan, navsim_python, navsim_timing, sample, tmp) -> None:
    """Time NAVSIM's ``pdm_score`` of ``metric_set`` (navsim_timing.py ``--version``) one candidate at a time on
    ``scene`` and print its ratio to our per-candidate CPU time at ``len(cands)`` for that metric set's rows; the
    NAVSIM figures are stored on those rows (``navsim_per_candidate_cpu_s``, ``navsim_ratio``)."""
    path = os.path.join(tmp, "bulk.npy")
    np.save(path, cands)
    cmd = [navsim_python or sys.executable, navsim_timing, "--navsim", navsim, "--nuplan", nuplan or navsim]
    cmd += ["--scene", scene, "--candidates", path, "--sample", str(sample), "--no-batched", "--version", metric_set]
    out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    label = NAVSIM_RELEASE[metric_set]
    if out.returncode != 0:
        print(f"{label} timing failed:\n" + out.stderr[-2000:])
        return
    nav = json.loads(out.stdout.strip().splitlines()[-1])
    n = len(cands)
    name = os.path.basename(scene).split(".")[0]
    for r in rows:
        if r["scene"] == name and r["metric_set"] == metric_set:
            ours = r[n] / n
            theirs = nav.get("per_candidate_cpu_s", nav["per_candidate_s"])  # CPU time on both sides
            ratio = theirs / ours
            r.update(navsim_per_candidate_cpu_s=theirs, navsim_per_candidate_s=nav["per_candidate_s"])
            r["navsim_ratio"] = ratio
            ok = "met" if ratio >= TARGET_NAVSIM_RATIO else "NOT met"
            print(
                f"{label} pdm_score on {name} ({sample} candidates one by one): {theirs * 1e3:.1f} ms CPU "
                f"({nav['per_candidate_s'] * 1e3:.1f} ms wall) per candidate; "
                f"ours ({r['metric_set']}, {r['version']}) {ours * 1e6:.1f} us CPU per candidate at {n}: "
                f"{ratio:.0f}x (>= {TARGET_NAVSIM_RATIO:.0f}x: {ok})"
            )
