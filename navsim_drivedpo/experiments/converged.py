"""Safety DPO after converged distillation, against an equal-compute control (``drivedpo ablate --preset
dpo-converged``; docs/ablation.md).

Protocol, each step resumable (a run's ``result.json`` is written atomically; a complete run with the same
fingerprint is skipped):

1. **data**: the suite, vocabulary, cache and features of experiments/ablation.py (``prepare_data``), and, when
   ``replication_suite_seed`` is set, a **replication test split**: the test-split scenes of a suite of
   ``replication_suite_scenes`` scenes of that seed, their cache and features (``features/replication``). It is
   never trained on and never used for a choice; every run is scored on it like on test.
2. **converged start** (chosen on val only): step 0 is the ``unified`` run (``distill_epochs`` of distillation,
   cosine); step c >= 1 (run ``cycle<c>``) continues step c - 1 with ``dpo_epochs`` more epochs of distillation
   with the second stage's settings (the schedule restarted, a fresh AdamW, BatchNorm frozen: exactly the
   control's). The start is the first step c whose next cycle raises the **mean val PDMS over seeds** by less
   than ``plateau_tol`` (:func:`paired_stats.plateau_step`); its control is step c + 1, already trained by the
   rule. No start has more than ``max_start_epochs`` epochs (the cap: if the rule never fires, the last step
   within the cap is the start, flagged ``capped``; ``start_rule: cap`` skips the rule and starts at the cap,
   e.g. the paper's 30 epochs). A seed whose step is done may run its next cycle before the
   other seeds finish theirs (speculative; an unneeded cycle is reported, not used).
3. **DPO stage**: every DPO variant from the start, ``dpo_epochs`` epochs (same steps, learning rate, schedule,
   data order as the control's cycle); K = N / ``dpo_sample_divisor``.
4. **tables** (``converged.md``, ``converged.json``): per split (train, val, test, replication)
   mean ± std over seeds; per-scene paired differences variant − control (same start and seed) with a two-level
   bootstrap 95 % interval over seeds and scenes and the minimum detectable effect (experiments/paired_stats.py);
   the control's gain over the start; per family; the unsafe share; sharpness and the pair-touch rate of the start
   and of every DPO policy (training/pair_diagnostics.py, val); the plateau trace; the costs.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import FIRST_COMPLETED, wait
from typing import Any, Dict, List, Optional, Tuple

from ..common.atomic import atomic_write_json, atomic_write_text
from . import ablation_pool
from .ablation_config import AblationConfig, _sha
from .ablation_data import family_names, feature_chunks, gen_chunk, manifest, prepare_data, read_json
from .ablation_pool import chunks, pmap
from .ablation_runs import RESULT, run_complete, run_dir, run_job
from .converged_tables import (  # noqa: F401 (read_summary: the protocol's reader, kept importable from here)
    REPLICATION,
    converged_markdown,
    read_summary,
    step_epochs,
    step_name,
    summarize_converged,
)
from .paired_stats import plateau_step

#: the order the DPO variants run in once the start is known: the paper's rule and ours first, so that a protocol
#: stopped early (a budget) has the main comparisons for every seed
DPO_PRIORITY = ("dpo_imitation", "dpo_mode", "dpo_distance", "dpo_vanilla")
#: how many steps of the start chain a seed may run ahead of the slowest seed (keeps every worker busy)
SPECULATE = 2


def _log(msg: str) -> None:
    print(f"[converged] {msg}", flush=True)


# ================================================================================= replication split
def _replication(cfg: AblationConfig, out: str, vocab: str, timings: Dict[str, float]) -> Optional[Dict[str, str]]:
    """Scenes, cache and features of the replication test split; returns {token: family} (None if not set)."""
    if cfg.replication_suite_seed is None:
        return None
    from ..caches import build_cache
    from ..synthetic.generator import scene_token, split_of

    rdir = os.path.join(out, REPLICATION)
    fam_path = os.path.join(rdir, "families.json")
    fdone = os.path.join(out, "features", REPLICATION, "done.json")
    if os.path.exists(fam_path) and os.path.exists(fdone):
        return read_json(fam_path)["families"]
    t0 = time.perf_counter()
    seed, fams = cfg.replication_suite_seed, family_names()
    idx = [i for i in range(cfg.replication_suite_scenes) if split_of(seed, i // len(fams)) == "test"]
    families = {scene_token(seed, i, fams[i % len(fams)]): fams[i % len(fams)] for i in idx}
    pool = set(read_json(os.path.join(out, "pool_tokens.json"))["tokens"])
    suite = {e["token"] for e in manifest(os.path.join(out, "scenes"))}
    common = (pool | suite) & set(families)
    if common:
        raise ValueError(
            f"AblationConfig.replication_suite_seed: {len(common)} replication scenes in the pool or suite"
        )
    scenes = os.path.join(rdir, "scenes")
    pmap(gen_chunk, [(scenes, seed, c) for c in chunks(idx, cfg.workers * 4)], cfg.workers)
    cache = os.path.join(rdir, "pdms_cache")
    if not os.path.exists(os.path.join(cache, ".ablation_complete")):
        rep = build_cache(cache, vocab, scenes_dir=scenes, workers=cfg.workers, progress=False)
        if rep.failed:
            raise RuntimeError(f"replication cache failed on {len(rep.failed)} scenes: {list(rep.failed)[:3]}")
        atomic_write_text(os.path.join(cache, ".ablation_complete"), "ok\n")
    from ..scenes.io import list_scene_files

    files = list_scene_files(scenes)
    paths = feature_chunks(cfg, os.path.join(out, "features", REPLICATION), files, vocab, cache)
    atomic_write_json(fam_path, {"seed": seed, "suite_scenes": cfg.replication_suite_scenes, "families": families})
    atomic_write_json(fdone, {"chunks": [os.path.basename(p) for p in paths], "scenes": len(files)})
    timings["replication_data"] = time.perf_counter() - t0
    _log(f"replication split: {len(files)} test scenes of suite seed {seed}")
    return families


# ============================================================================================ jobs
def _policy_rel(out: str, name: str, seed: int) -> str:
    return os.path.relpath(os.path.join(run_dir(out, name, seed), "distill", "policy.pt"), out)


def _job(cfg: AblationConfig, out: str, kind: str, c: int, seed: int, variant: str = "control") -> Dict[str, Any]:
    """A job: ``kind`` 'step' (step c of the start chain) or 'dpo' (``variant`` from step c)."""
    fp = _sha([cfg.run_fingerprint(), "converged"])  # its runs are scored on more splits than the fixed protocol's
    if kind == "step" and c == 0:
        return dict(key=("unified", seed), variant="unified", seed=seed, kw={"fingerprint": fp})
    if kind == "step":
        init, name, base = _policy_rel(out, step_name(c - 1), seed), step_name(c), step_epochs(cfg, c - 1)
        variant = "control"
    else:
        init, name, base = _policy_rel(out, step_name(c), seed), variant, step_epochs(cfg, c)
    kw = {"run_name": name, "init_policy": init, "base_epochs": base, "fingerprint": _sha([fp, init])}
    return dict(key=(name, seed), variant=variant, seed=seed, kw=kw)


class _Plan:
    """Which runs the protocol needs, given the results so far (the plateau decision is made on val)."""

    def __init__(self, cfg: AblationConfig):
        self.cfg = cfg
        self.max_step = (cfg.max_start_epochs - cfg.distill_epochs) // cfg.dpo_epochs + 1  # the cap's control
        self.dpo_variants = [v for v in cfg.variants if v != "control"]

    def val(self, results, c: int) -> Optional[List[float]]:
        vals = [results.get((step_name(c), s)) for s in range(self.cfg.seeds)]
        return None if any(v is None for v in vals) else [v["val"]["all"]["PDMS"] for v in vals]

    def decision(self, results) -> Tuple[Optional[int], bool]:
        """(start step, capped) once decidable, else (None, False)."""
        trace: List[List[float]] = []
        for c in range(self.max_step + 1):
            v = self.val(results, c)
            if v is None:
                break
            trace.append(v)
        c = plateau_step(trace, self.cfg.plateau_tol) if self.cfg.start_rule == "plateau" else None
        if c is not None and c + 1 <= self.max_step:
            return c, False
        if len(trace) == self.max_step + 1:
            return self.max_step - 1, True
        return None, False

    def needed(self, results) -> List[Tuple[str, int, int, str]]:
        """Jobs (kind, step, seed, variant) to run now, most urgent first."""
        start, _ = self.decision(results)
        S = range(self.cfg.seeds)
        if start is not None:  # variant by variant (every seed), in :data:`DPO_PRIORITY` order
            order = sorted(self.dpo_variants, key=lambda v: DPO_PRIORITY.index(v) if v in DPO_PRIORITY else 99)
            return [("dpo", start, s, v) for v in order for s in S if (v, s) not in results]
        nxt = {}
        for s in S:
            done = [c for c in range(self.max_step + 1) if (step_name(c), s) in results]
            nxt[s] = (max(done) + 1) if done else 0
        lag = min(nxt.values())
        # the seeds that are behind first (the decision needs every seed); a seed may run up to SPECULATE steps
        # ahead of the slowest one (its next cycle is needed unless the rule fires on the steps still running)
        jobs = [("step", n, s, "control") for s, n in nxt.items() if n <= min(self.max_step, lag + SPECULATE)]
        return sorted(jobs, key=lambda j: j[1])


def _run_jobs(cfg: AblationConfig, out: str, extra: Optional[Dict[str, Dict[str, str]]]) -> Dict:
    plan = _Plan(cfg)
    results: Dict[Tuple[str, int], Dict] = {}
    cd = cfg.to_dict()

    def spec(j):
        kind, c, s, v = j
        return _job(cfg, out, kind, c, s, v)

    def complete(sp) -> Optional[Dict]:
        name, s = sp["key"]
        if run_complete(out, name, s, sp["kw"]["fingerprint"]):
            return read_json(os.path.join(run_dir(out, name, s), RESULT))
        return None

    def call(sp):
        return (run_job, out, cd, sp["variant"], sp["seed"], *_args(sp))

    def _args(sp):
        kw = sp["kw"]
        return (kw.get("run_name"), kw.get("init_policy"), kw.get("base_epochs"), kw["fingerprint"], extra, True)

    running: Dict[Any, Tuple[Tuple[str, int], float]] = {}
    failures: List[str] = []
    while True:
        found = True
        while found:  # a complete run found on disk (resume) may change the plan: replan until stable
            found, todo = False, []
            busy = {k for k, _ in running.values()}
            for j in plan.needed(results):
                sp = spec(j)
                if sp["key"] in results or sp["key"] in busy:
                    continue
                r = complete(sp)
                if r is not None:
                    results[sp["key"]], found = r, True
                    continue
                todo.append(sp)
        ex = ablation_pool.current()
        if ex is None:
            if not todo:
                break
            sp = todo[0]
            t = time.perf_counter()
            fn, *a = call(sp)
            results[sp["key"]] = fn(*a)
            _log(f"run {sp['key'][0]} seed {sp['key'][1]}: done in {time.perf_counter() - t:.0f} s")
            continue
        while todo and len(running) < cfg.workers:
            sp = todo.pop(0)
            fn, *a = call(sp)
            running[ex.submit(fn, *a)] = (sp["key"], time.perf_counter())
            _log(f"run {sp['key'][0]} seed {sp['key'][1]}: started")
        if not running:
            break
        done, _ = wait(list(running), return_when=FIRST_COMPLETED)
        for f in done:
            key, t = running.pop(f)
            try:
                results[key] = f.result()
                _log(f"run {key[0]} seed {key[1]}: done in {time.perf_counter() - t:.0f} s")
            except Exception as e:
                failures.append(f"{key}: {type(e).__name__}: {e}")
                _log(f"run {key} FAILED: {e}")
        if failures and not running:
            break
    if failures:
        raise RuntimeError("converged runs failed (rerun to resume the rest):\n  " + "\n  ".join(failures))
    start, capped = plan.decision(results)
    if start is None:
        raise RuntimeError("converged: the start could not be decided (incomplete runs)")
    return {"results": results, "start": start, "capped": capped, "max_step": plan.max_step}


# ============================================================================================ driver
def run_converged(cfg: AblationConfig, out: str) -> Dict[str, Any]:
    """Run (or resume) the converged protocol into ``out``; returns the summary written to ``converged.json``."""
    if cfg.protocol != "converged":
        raise ValueError(f"AblationConfig.protocol: run_converged needs 'converged', got {cfg.protocol!r}")
    with ablation_pool.process_pool(cfg.workers):
        return _run(cfg, out)


def _run(cfg: AblationConfig, out: str) -> Dict[str, Any]:
    t_all = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    timings = read_json(os.path.join(out, "timings.json")) or {}
    vocab = prepare_data(cfg, out, timings)
    families = _replication(cfg, out, vocab, timings)
    atomic_write_json(os.path.join(out, "timings.json"), timings, indent=1)
    extra = {REPLICATION: families} if families else None
    rule = f"plateau tol {cfg.plateau_tol:g} on val" if cfg.start_rule == "plateau" else "start at the cap"
    _log(f"runs: start chain ({rule}, cap {cfg.max_start_epochs} epochs), then {len(cfg.variants) - 1} DPO variants")
    t = time.perf_counter()
    state = _run_jobs(cfg, out, extra)
    if time.perf_counter() - t > 5.0:
        timings["runs_this_invocation"] = time.perf_counter() - t
    timings["total_this_invocation"] = time.perf_counter() - t_all
    atomic_write_json(os.path.join(out, "timings.json"), timings, indent=1)
    summary = summarize_converged(cfg, out, state, timings)
    atomic_write_json(os.path.join(out, "converged.json"), summary, indent=1)
    text = converged_markdown(cfg, summary)
    atomic_write_text(os.path.join(out, "converged.md"), text)
    print(text)
    return summary
