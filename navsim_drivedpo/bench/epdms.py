"""``drivedpo bench epdms``: NAVSIM v2 EPDMS scoring of every anchor against v1.1 PDMS, side by side in one run.

Per scene, the same vocabulary is scored with two scorer objects (``scoring.scorer.Scorer``; default the v1.1
``scoring.pdm_scorer.PDM_SCORER`` and the v2 ``scoring.v2.EPDM_SCORER``: one stage, log replay, human filter;
each labelled by its ``metric_set``), alternating the two ``repeat`` times
so both see the same machine load; printed: CPU seconds per scene (process time, one core) of each, their
ratio (target: v2 within 1.5x of v1.1, issue 16), and the navtrain projection (103k scenes) in core-hours.
Scenes: the v2 fixture scenes (``pdm-scene/1`` JSON with ``navsim_v2`` blocks: traffic lights, ego history, the
human trajectory), or synthetic ones when no folder is given.
"""

from __future__ import annotations

import glob
import os
import statistics
import time
from typing import Any, List, Optional, Tuple

import numpy as np

NAVTRAIN_SCENES = 103_288
TARGET_RATIO = 1.5


def _scenes(scenes_json: Optional[str], n_synthetic: int) -> List[tuple]:
    if scenes_json:
        from ..scenes.scene_json import load_scene_json

        files = sorted(glob.glob(os.path.join(scenes_json, "*.json")))
        if not files:
            raise FileNotFoundError(f"--scenes-json: no *.json in {scenes_json}")
        return [(os.path.basename(f)[:-5], load_scene_json(f)) for f in files]
    import tempfile

    from ..scenes.io import list_scene_files, load_scene
    from ..synthetic.generator import generate_suite

    d = tempfile.mkdtemp(prefix="bench_epdms_")
    generate_suite(d, n_synthetic, seed=0, progress=False)
    out = []
    for f in list_scene_files(d):
        m = load_scene(f, with_sensors=False).metric
        out.append((f"{m.family}:{m.token[:6]}", m))
    return out


def bench_epdms(
    vocabulary: Optional[str] = None,
    scenes_json: Optional[str] = None,
    repeat: int = 3,
    synthetic: int = 6,
    backend: Optional[str] = None,
    scorers: Optional[Tuple[Any, Any]] = None,
) -> dict:
    """Run the benchmark, print one line per scene and the summary; return the figures. ``scorers``: (the
    baseline, the compared) scorer objects, default (``PDM_SCORER``, ``EPDM_SCORER``); the figures' keys stay
    ``v1_1`` (the baseline) and ``v2`` (the compared)."""
    from ..anchors.vocabulary import interval_of, load_vocabulary
    from ..scoring.allocator import keep_freed_memory

    if scorers is None:
        from ..scoring.pdm_scorer import PDM_SCORER
        from ..scoring.v2 import EPDM_SCORER

        scorers = (PDM_SCORER, EPDM_SCORER)
    first, second = scorers
    la, lb = first.metric_set, second.metric_set
    keep_freed_memory()  # as the cache workers score (opt-in process tuning, scoring/allocator.py)
    from ..simulation.backend import resolve_backend

    if vocabulary is None:
        from ..anchors.vocabulary import default_vocabulary_path

        vocabulary = default_vocabulary_path()
    vocab = np.asarray(load_vocabulary(vocabulary), np.float64)
    dt = interval_of(vocab)
    backend = resolve_backend(backend)
    scenes = _scenes(scenes_json, synthetic)
    print(
        f"bench epdms: {len(vocab)} anchors ({vocabulary}), backend {backend}, {len(scenes)} scenes, {repeat} repeats"
    )
    rows = []
    for name, scene in scenes:
        first.score(scene, vocab[:64], dt, backend=backend)  # kernels loaded, caches warm
        second.score(scene, vocab[:64], dt, backend=backend)
        t1, t2 = [], []
        for _ in range(max(1, repeat)):
            t = time.process_time()
            first.score(scene, vocab, dt, backend=backend)
            t1.append(time.process_time() - t)
            t = time.process_time()
            second.score(scene, vocab, dt, backend=backend)
            t2.append(time.process_time() - t)
        a, b = statistics.median(t1), statistics.median(t2)
        rows.append((name, a, b))
        print(f"  {name:<40} {la} {a:.3f} s   {lb} {b:.3f} s   {lb} / {la} {b / a:.2f}")
    v1 = float(np.mean([r[1] for r in rows]))
    v2 = float(np.mean([r[2] for r in rows]))
    ratio = v2 / v1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"mean CPU s per scene: {la} {v1:.3f}, {lb} {v2:.3f}; ratio {ratio:.2f} (target <= {TARGET_RATIO}: "
        f"{'met' if ratio <= TARGET_RATIO else 'NOT met'}); per-scene ratios "
        f"{min(r[2] / r[1] for r in rows):.2f}-{max(r[2] / r[1] for r in rows):.2f}"
    )
    print(
        f"navtrain projection ({NAVTRAIN_SCENES:,} scenes x {len(vocab)} anchors): {la} "
        f"{v1 * NAVTRAIN_SCENES / 3600:.1f} core-h, {lb} {v2 * NAVTRAIN_SCENES / 3600:.1f} core-h (load {load:.1f})"
    )
    return {"v1_1": v1, "v2": v2, "ratio": ratio, "rows": rows, "load": load}
