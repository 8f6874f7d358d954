"""The ablation protocol of the paper's Table 3 (paradigm, supervision) and Table 4 (Safety DPO rejection).

``drivedpo ablate --preset proving-ground --out DIR`` (docs/ablation.md) runs, each step resumable:

1. **suite**: ``suite_scenes`` synthetic scenes of ``suite_seed`` (70 / 15 / 15 train / val / test per family),
   generated in ``workers`` processes;
2. **vocabulary**: k-means (N = ``anchors``) of a pool of human drives of the *other* seed ``pool_seed``
   (:func:`navsim_drivedpo.synthetic.pool.human_pool`: world builder only), so no evaluated scene is in the
   pool (checked: ``pool_tokens.json`` ∩ suite tokens = ∅); the nearest-anchor distance to the human is
   reported for train and test;
3. **cache**: per-anchor PDMS of every scene (our scorer);
4. **features**: the agent's feature / target builders over the train, val and test splits, once, in
   ``features/`` (val is reported beside train and test; a choice may be made on val, never on test);
5. **runs**: every (variant, seed) in its own process (1 torch thread), ``workers`` at a time. ``unified`` is
   trained once per seed and shared: ``control`` and the DPO variants start from its ``policy.pt`` with the same
   second stage (``dpo_epochs`` epochs, ``dpo_lr``, the schedule restarted, a fresh AdamW, BatchNorm frozen, the
   same data order: a pure function of seed and epoch); the only difference is the loss (distillation for
   ``control``, Safety DPO with K = N / 8 sampled anchors for the DPO variants). Each run writes
   ``runs/seed<S>/<variant>/result.json`` atomically when done; a complete result with the same configuration
   fingerprint is skipped on rerun, and a killed run resumes after its last complete epoch;
6. **evaluation**: a policy's output is one vocabulary anchor, so its PDM sub-scores are the cache row of
   that anchor (exactly the scorer's result; ``tests/experiments`` checks against ``evaluate_agent``).
   PDM-Closed (privileged) and the human are evaluated with ``evaluate_agent`` on the same test split;
7. **tables**: ``ablation.csv`` (every run × split × family), ``ablation_summary.csv`` (mean, std over seeds)
   and ``ablation.md`` (configuration, tables, vocabulary distances, DPO diagnostics, costs per stage).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import FIRST_COMPLETED, wait
from typing import Dict, List, Tuple

from ..common.atomic import atomic_write_json
from . import ablation_pool
from .ablation_config import FROM_UNIFIED, VARIANT_NAMES, AblationConfig
from .ablation_data import SPLITS, anchor_distances, load_features, prepare_data, read_json
from .ablation_runs import (
    HELDOUT_KEYS,
    METRICS,
    RESULT,
    UNSAFE_TAU,
    evaluate_run,
    ref_job,
    run_complete,
    run_dir,
    run_job,
)
from .ablation_tables import REFERENCES, summarize, write_tables

# the pipeline's steps live in ablation_data (1-4), ablation_runs (5-6) and ablation_tables (7); their public names
# are re-exported here, where the protocol's callers have always found them
__all__ = [
    "run_ablation",
    "evaluate_run",
    "summarize",
    "write_tables",
    "prepare_data",
    "load_features",
    "anchor_distances",
    "METRICS",
    "SPLITS",
    "UNSAFE_TAU",
    "HELDOUT_KEYS",
    "RESULT",
    "REFERENCES",
    "VARIANT_NAMES",
]


def _log(msg: str) -> None:
    print(f"[ablate] {msg}", flush=True)


def _run_all(cfg: AblationConfig, out: str) -> Tuple[Dict[Tuple[str, int], Dict], Dict[str, Dict]]:
    """Every (variant, seed) run and the references; ``workers`` processes; dependents after their unified run."""
    fp_run, fp_data = cfg.run_fingerprint(), cfg.data_fingerprint()
    need = list(cfg.variants)
    if any(v in FROM_UNIFIED for v in need) and "unified" not in need:
        need.append("unified")  # trained (shared), not tabulated
    first = [("unified", s) for s in range(cfg.seeds) if "unified" in need]
    rest = [(v, s) for s in range(cfg.seeds) for v in need if v != "unified" and v not in FROM_UNIFIED]
    dependents = [(v, s) for s in range(cfg.seeds) for v in need if v in FROM_UNIFIED]
    results: Dict[Tuple[str, int], Dict] = {}
    refs: Dict[str, Dict] = {}
    ready = first + rest + ([("ref", n) for n, _ in REFERENCES] if cfg.references else [])
    skipped = 0
    for job in list(ready) + dependents:
        v, s = job
        if v != "ref" and run_complete(out, v, s, fp_run):
            results[job] = read_json(os.path.join(run_dir(out, v, s), RESULT))
            skipped += 1
    if skipped:
        _log(f"runs: {skipped} complete runs skipped (resume)")
    ready = [j for j in ready if j not in results]
    waiting = [j for j in dependents if j not in results]
    cd = cfg.to_dict()
    failures: List[str] = []

    def submit(ex, job):
        v, s = job
        t = time.perf_counter()
        f = ex.submit(ref_job, out, s, fp_data) if v == "ref" else ex.submit(run_job, out, cd, v, s)
        return f, job, t

    def unlocked():
        nonlocal waiting
        now = [j for j in waiting if ("unified", j[1]) in results]
        waiting = [j for j in waiting if j not in now]
        return now

    ready = unlocked() + ready  # dependents whose unified run is already complete go first
    ex = ablation_pool.current()
    if ex is None:
        while ready:
            job = ready.pop(0)
            v, s = job
            r = ref_job(out, s, fp_data) if v == "ref" else run_job(out, cd, v, s)
            _store(job, r, results, refs)
            ready = unlocked() + ready
    else:
        running = {}
        while ready or running:
            while ready and len(running) < cfg.workers:
                f, job, t = submit(ex, ready.pop(0))
                running[f] = (job, t)
            done, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for f in done:
                job, t = running.pop(f)
                try:
                    _store(job, f.result(), results, refs)
                    _log(f"run {job[0]} seed {job[1]}: done in {time.perf_counter() - t:.0f} s")
                except Exception as e:  # keep the other runs going; report at the end
                    failures.append(f"{job}: {type(e).__name__}: {e}")
                    _log(f"run {job} FAILED: {e}")
            ready = unlocked() + ready
    if waiting:
        failures += [f"{j}: its unified run did not complete" for j in waiting]
    if failures:
        raise RuntimeError("ablation runs failed (rerun to resume the rest):\n  " + "\n  ".join(failures))
    return results, refs


def _store(job, r, results, refs) -> None:
    if job[0] == "ref":
        refs[job[1]] = r
    else:
        results[job] = r


def run_ablation(cfg: AblationConfig, out: str) -> "object":
    """Run (or resume) the whole protocol into ``out``; returns the per-run table (pandas DataFrame)."""
    with ablation_pool.process_pool(cfg.workers):
        return _run_ablation(cfg, out)


def _run_ablation(cfg: AblationConfig, out: str) -> "object":
    t_all = time.perf_counter()
    timings = read_json(os.path.join(out, "timings.json")) or {}
    vocab = prepare_data(cfg, out, timings)
    _log(f"5/6 runs: {len(cfg.variants)} variants x {cfg.seeds} seeds, {cfg.workers} processes")
    t = time.perf_counter()
    results, refs = _run_all(cfg, out)
    if time.perf_counter() - t > 5.0:
        timings["runs"] = time.perf_counter() - t
    _log("6/6 tables")
    timings["total_this_invocation"] = time.perf_counter() - t_all
    atomic_write_json(os.path.join(out, "timings.json"), timings, indent=1)
    df = write_tables(cfg, out, results, refs, vocab, timings)
    return df
