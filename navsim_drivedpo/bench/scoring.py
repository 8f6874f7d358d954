"""Scoring benchmark: seconds per scene for every anchor of a vocabulary, anchors/s, peak memory, one core.

Both backends run side by side in the same process, scene by scene: the numpy reference path and the compiled
path (numba kernels, when installed), at the vocabulary's size and at twice it (the vocabulary plus its mirror
image, y -> -y: 16,384 anchors for the public 8192 one). Per scene the time includes building the scene's
scoring context (map raster), as a cache build pays it. The summary gives the ratio and the navtrain-scale
projection (:data:`NAVTRAIN_SCENES` scenes) in core-hours, against the targets of issue 14, and the CPU time of
every stage per backend (:func:`print_stage_split`).

Inputs are arguments (:func:`run_scoring_bench`; ``drivedpo bench score``): the vocabulary (default: the package's
default vocabulary), an optional folder of pdm-scene/1 JSON scenes (``make bench`` passes the edge scenes of
``tests/fixtures/scenes_json``) plus three synthetic scenes. With ``navsim`` (a NAVSIM v1.1 checkout) and
``navsim_timing`` (the timing script, ``dev/navsim_parity/navsim_timing.py`` in a checkout), NAVSIM's own
per-candidate and batched scoring of the same anchors on the first JSON scene run in the same invocation (in
NAVSIM's environment, as a subprocess), and both ratios are printed.
"""

from __future__ import annotations

import glob
import json
import os
import resource
import subprocess
import sys
import time
from typing import Any, List, Optional, Tuple

#: the JSON scenes timed when present in ``scenes_json`` (else every ``*.json`` of it)
JSON_SCENES = (
    "straight_3lane_lead",
    "intersection_crossing_ttc",
    "oncoming_lane_ddc",
    "static_objects_nc_half",
    "objects_mid_horizon",
)
SYNTHETIC_FAMILIES = ("lead_braking", "intersection", "multilane_lane_change")
NAVTRAIN_SCENES = 103_000  # navtrain scenes, for the core-hour projection
TARGET_S_PER_SCENE = 0.15  # s per 8192-anchor scene on one core (compiled path)
TARGET_RATIO = 3.0  # compiled path vs numpy path, same run
TARGET_CORE_HOURS = 5.0  # navtrain projection, 8192 anchors


def _one_core() -> None:
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
        os.environ[v] = "1"
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass


def json_scene_files(scenes_json: Optional[str]) -> List[str]:
    """The JSON scene files of ``scenes_json`` to time: :data:`JSON_SCENES` where present, else all, sorted."""
    if not scenes_json:
        return []
    if not os.path.isdir(scenes_json):
        raise FileNotFoundError(f"--scenes-json: {scenes_json} is not a directory")
    named = [os.path.join(scenes_json, n + ".json") for n in JSON_SCENES]
    named = [p for p in named if os.path.isfile(p)]
    return named or sorted(glob.glob(os.path.join(scenes_json, "*.json")))


def print_stage_split(scenes, anchors, interval: float, backends, scorer: Any = None) -> None:
    """CPU ms per scene of every stage (the ``stage_times`` option of the v1.1 scorer object, default
    ``scoring.pdm_scorer.PDM_SCORER``), mean over the scenes, per backend, in a separate pass (the timing above
    runs without the stage timer)."""
    scorer = _v11_scorer(scorer)
    split = {}
    for b in backends:
        times = {}
        for _, scene, _ in scenes:
            scorer.score(scene, anchors, interval, backend=b, stage_times=times)
        split[b] = {k: v / len(scenes) * 1e3 for k, v in times.items()}
    keys = list(split[backends[-1]]) + [k for k in split[backends[0]] if k not in split[backends[-1]]]
    print(f"stage split at {len(anchors)} anchors (cpu ms per scene, mean over {len(scenes)} scenes):")
    print("  " + f"{'stage':<30}" + "".join(f"{b:>9}" for b in backends))
    for k in keys:
        print("  " + f"{k:<30}" + "".join(f"{split[b][k]:9.1f}" if k in split[b] else f"{'-':>9}" for b in backends))
    print("  " + f"{'total':<30}" + "".join(f"{sum(split[b].values()):9.1f}" for b in backends))


def _v11_scorer(scorer: Any) -> Any:
    """The scorer this bench times: a NAVSIM v1.1 scorer object (default ``PDM_SCORER``); it reads its
    ``metric_set`` (the stage split and the NAVSIM v1.1 comparison need v1.1)."""
    if scorer is None:
        from ..scoring.pdm_scorer import PDM_SCORER

        return PDM_SCORER
    if getattr(scorer, "metric_set", None) != "v1.1":
        raise ValueError(f"scorer: bench score times a NAVSIM v1.1 scorer, got {scorer!r}")
    return scorer


def _bench_scenes(scenes_json: Optional[str]) -> List[Tuple[str, object, Optional[str]]]:
    """``(name, MetricScene, JSON path or None)`` of the timed scenes: the JSON scenes of ``scenes_json``
    (:func:`json_scene_files`), then one synthetic scene of each :data:`SYNTHETIC_FAMILIES`."""
    from ..scenes.scene_json import load_scene_json
    from ..synthetic.generator import generate_scene

    scenes: List[Tuple[str, object, Optional[str]]] = []
    for p in json_scene_files(scenes_json):
        scenes.append((os.path.splitext(os.path.basename(p))[0], load_scene_json(p), p))
    for fam in SYNTHETIC_FAMILIES:
        scenes.append((f"synthetic:{fam}", generate_scene(fam, 0, 1).metric, None))
    return scenes


def _warm_up(scorer: Any, scene: Any, anchors, interval: float, backends: List[str]) -> None:
    """Score 256 anchors of ``scene`` once per backend so imports and kernel loading stay out of the timings; the
    first call (last backend) is timed and printed."""
    t0 = time.perf_counter()
    warm = anchors[:256]  # >= 20,000 box points: the raster path, so every kernel is loaded (or compiled) here
    scorer.score(scene, warm, interval, backend=backends[-1])  # imports, JIT cache load
    print(f"first call ({backends[-1]}: imports, kernel cache load or compile): {time.perf_counter() - t0:.2f} s")
    for b in backends:
        scorer.score(scene, warm, interval, backend=b)  # warm-up


def _time_scene(scorer: Any, scene: Any, cands, interval: float, backend: str, repeat: int):
    """``(best wall s, best cpu s, mean PDMS)`` of scoring ``cands`` (N, T, 3) on ``scene`` ``repeat`` times."""
    import numpy as np

    best = cpu = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        res = scorer.score(scene, cands, interval, backend=backend)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        best = dt if best is None else min(best, dt)
        cpu = dc if cpu is None else min(cpu, dc)
    return best, cpu, float(np.mean(res.score))


def _time_anchor_sets(scorer: Any, scenes, anchors, interval: float, backends: List[str], repeat: int):
    """Time every scene on every backend at the vocabulary's size and at twice it (plus the mirror image y -> -y),
    printing one line per scene. Returns ``(summary, rows)``: ``summary[n_anchors][backend]`` the cpu s per scene
    (array over scenes), ``rows`` ``(name, wall s, mean PDMS, cpu s)`` of the last backend at the vocabulary size."""
    import numpy as np

    mirrored = anchors * np.array([1.0, -1.0, -1.0])
    sets = [(len(anchors), anchors), (2 * len(anchors), np.concatenate([anchors, mirrored]))]
    summary = {}
    rows = []
    for n_anchors, cands in sets:
        print(f"{n_anchors} anchors per scene (seconds per scene: best wall of {repeat}, cpu)")
        per = {b: [] for b in backends}
        for name, scene, _ in scenes:
            line = f"  {name:<34}"
            for b in backends:  # side by side, scene by scene
                per[b].append(_time_scene(scorer, scene, cands, interval, b, repeat))
                best, cpu, _ = per[b][-1]
                line += f"  {b} {best:6.3f} s (cpu {cpu:.3f})"
            if len(backends) == 2:
                line += f"  x{per['numpy'][-1][1] / per['numba'][-1][1]:.1f}"
            print(line + f"  mean PDMS {per[backends[-1]][-1][2]:.3f}")
            if n_anchors == len(anchors):
                rows.append((name, per[backends[-1]][-1][0], per[backends[-1]][-1][2], per[backends[-1]][-1][1]))
        summary[n_anchors] = {b: np.array([r[1] for r in per[b]]) for b in backends}
    return summary, rows


def _print_summary(summary, rows, n_vocab: int, n_scenes: int, backends: List[str]) -> None:
    """Mean wall and anchors/s, peak RSS, and the cpu s per scene with the navtrain projection per anchor count."""
    import numpy as np

    secs = np.array([r[1] for r in rows])
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(
        f"mean {secs.mean():.3f} s/scene wall ({backends[-1]}), {n_vocab / secs.mean():.0f} anchors/s, "
        f"peak RSS {peak_mb:.0f} MB; load average now {os.getloadavg()[0]:.2f}"
    )
    print(f"summary (mean cpu s/scene over {n_scenes} scenes; projection: {NAVTRAIN_SCENES:,} scenes, one core):")
    for n_anchors, by in summary.items():
        parts = [f"{b} {by[b].mean():.3f} s ({by[b].mean() * NAVTRAIN_SCENES / 3600:.1f} core-h)" for b in backends]
        line = f"  {n_anchors:>6} anchors: " + ", ".join(parts)
        if len(backends) == 2:
            line += f", ratio {by['numpy'].mean() / by['numba'].mean():.1f}x"
        print(line)


def _print_targets(by, n_vocab: int, backends: List[str]) -> None:
    """Met / NOT met for the issue-14 targets at the vocabulary size (``by[backend]``: cpu s per scene)."""
    fast = by[backends[-1]].mean()
    checks = [
        (f"<= {TARGET_S_PER_SCENE} s per scene", fast <= TARGET_S_PER_SCENE),
        (f"<= {TARGET_CORE_HOURS} core-hours", fast * NAVTRAIN_SCENES / 3600 <= TARGET_CORE_HOURS),
    ]
    if len(backends) == 2:
        checks.append((f">= {TARGET_RATIO}x numpy", by["numpy"].mean() / fast >= TARGET_RATIO))
    print(
        f"targets at {n_vocab} anchors ({backends[-1]}): "
        + "; ".join(f"{k}: {'met' if ok else 'NOT met'}" for k, ok in checks)
    )


def _compare_navsim(
    scenes, rows, path: str, n_vocab: int, navsim: str, nuplan, navsim_python, navsim_timing: str, navsim_sample: int
) -> int:
    """Run NAVSIM's own timing script on the first JSON scene (subprocess) and print both ratios against our wall
    time on it; 1 when there is no JSON scene or the script failed, else 0."""
    if not scenes[0][2]:
        print("navsim comparison needs a JSON scene (--scenes-json DIR)")
        return 1
    cmd = [
        navsim_python or sys.executable,
        navsim_timing,
        "--navsim",
        navsim,
        "--nuplan",
        nuplan or navsim,
        "--scene",
        scenes[0][2],
        "--candidates",
        path,
        "--sample",
        str(navsim_sample),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    if out.returncode != 0:
        print("NAVSIM timing failed:\n" + out.stderr[-2000:])
        return 1
    nav = json.loads(out.stdout.strip().splitlines()[-1])
    ours = rows[0][1]
    print(
        f"NAVSIM v1.1 on {scenes[0][0]}: per-candidate pdm_score {nav['per_candidate_s'] * 1e3:.1f} ms "
        f"-> {nav['per_candidate_total_s']:.1f} s for {n_vocab}; batched simulate+score "
        f"{nav['batched_s']:.1f} s"
    )
    print(
        "ratios (same scene, same anchors, this run): per-candidate / ours = "
        f"{nav['per_candidate_total_s'] / ours:.0f}x, "
        f"batched / ours = {nav['batched_s'] / ours:.0f}x"
    )
    return 0


def run_scoring_bench(
    vocabulary: Optional[str] = None,
    scenes_json: Optional[str] = None,
    repeat: int = 1,
    navsim: Optional[str] = None,
    nuplan: Optional[str] = None,
    navsim_python: Optional[str] = None,
    navsim_timing: Optional[str] = None,
    navsim_sample: int = 100,
    scorer: Any = None,
) -> int:
    """Print the figures; returns an exit status (0, or 1 when the NAVSIM comparison failed). ``scorer``: the v1.1
    scorer object timed (default ``PDM_SCORER``); the header names its ``version``."""
    scorer = _v11_scorer(scorer)
    _one_core()
    import numpy as np

    from ..anchors.vocabulary import resolve_vocabulary_path
    from ..scoring.allocator import keep_freed_memory

    keep_freed_memory()  # as the cache workers score (opt-in process tuning, scoring/allocator.py)

    if navsim and not navsim_timing:
        raise ValueError("--navsim needs --navsim-timing FILE (dev/navsim_parity/navsim_timing.py of a checkout)")
    path = resolve_vocabulary_path(vocabulary)
    anchors = np.load(path, allow_pickle=False).astype(np.float64)
    interval = 0.1 if anchors.shape[1] == 40 else 0.5
    scenes = _bench_scenes(scenes_json)
    from ..simulation.backend import numba_available

    backends = ["numpy"] + (["numba"] if numba_available() else [])
    print(
        f"anchors: {path} {anchors.shape} at {interval} s; {len(scenes)} scenes; scorer {scorer.version}; one core; "
        "backends "
        f"{', '.join(backends)}; load average {os.getloadavg()[0]:.2f} (2 cores shared: figures are noisy)"
    )
    _warm_up(scorer, scenes[0][1], anchors, interval, backends)
    summary, rows = _time_anchor_sets(scorer, scenes, anchors, interval, backends, repeat)
    _print_summary(summary, rows, len(anchors), len(scenes), backends)
    print_stage_split(scenes, anchors, interval, backends, scorer)
    _print_targets(summary[len(anchors)], len(anchors), backends)
    if navsim:
        return _compare_navsim(
            scenes, rows, path, len(anchors), navsim, nuplan, navsim_python, navsim_timing, navsim_sample
        )
    return 0
