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
   within the cap is the start, flagged ``capped``). A seed whose step is done may run its next cycle before the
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

import json
import os
import time
from concurrent.futures import FIRST_COMPLETED, wait
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..common.atomic import atomic_write_json, atomic_write_text
from . import ablation as A
from .ablation_config import AblationConfig, _sha
from .paired_stats import plateau_step, summarize_pairs

REPLICATION = "replication"
#: the order the DPO variants run in once the start is known: the paper's rule and ours first, so that a protocol
#: stopped early (a budget) has the main comparisons for every seed
DPO_PRIORITY = ("dpo_imitation", "dpo_mode", "dpo_distance", "dpo_vanilla")
#: how many steps of the start chain a seed may run ahead of the slowest seed (keeps every worker busy)
SPECULATE = 2
#: splits a converged run is scored on (replication only when configured)
EVAL_SPLITS = ("train", "val", "test", REPLICATION)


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
        return A._read_json(fam_path)["families"]
    t0 = time.perf_counter()
    seed, fams = cfg.replication_suite_seed, A._families()
    idx = [i for i in range(cfg.replication_suite_scenes) if split_of(seed, i // len(fams)) == "test"]
    families = {scene_token(seed, i, fams[i % len(fams)]): fams[i % len(fams)] for i in idx}
    pool = set(A._read_json(os.path.join(out, "pool_tokens.json"))["tokens"])
    suite = {e["token"] for e in A._manifest(os.path.join(out, "scenes"))}
    common = (pool | suite) & set(families)
    if common:
        raise ValueError(
            f"AblationConfig.replication_suite_seed: {len(common)} replication scenes in the pool or suite"
        )
    scenes = os.path.join(rdir, "scenes")
    A._map(A._gen_chunk, [(scenes, seed, c) for c in A._chunks(idx, cfg.workers * 4)], cfg.workers)
    cache = os.path.join(rdir, "pdms_cache")
    if not os.path.exists(os.path.join(cache, ".ablation_complete")):
        rep = build_cache(cache, vocab, scenes_dir=scenes, workers=cfg.workers, progress=False)
        if rep.failed:
            raise RuntimeError(f"replication cache failed on {len(rep.failed)} scenes: {list(rep.failed)[:3]}")
        atomic_write_text(os.path.join(cache, ".ablation_complete"), "ok\n")
    from ..scenes.io import list_scene_files

    files = list_scene_files(scenes)
    d = os.path.join(out, "features", REPLICATION)
    os.makedirs(d, exist_ok=True)
    chunks = A._chunks(files, cfg.workers * 2)
    paths = [os.path.join(d, f"chunk{k:03d}.pt") for k in range(len(chunks))]
    kw = A._agent_kwargs(cfg, vocab, cache)
    A._map(A._feature_chunk, [(cfg.agent, kw, c, p) for c, p in zip(chunks, paths) if not os.path.exists(p)], 2)
    atomic_write_json(fam_path, {"seed": seed, "suite_scenes": cfg.replication_suite_scenes, "families": families})
    atomic_write_json(fdone, {"chunks": [os.path.basename(p) for p in paths], "scenes": len(files)})
    timings["replication_data"] = time.perf_counter() - t0
    _log(f"replication split: {len(files)} test scenes of suite seed {seed}")
    return families


# ============================================================================================ jobs
def _step_name(c: int) -> str:
    return "unified" if c == 0 else f"cycle{c}"


def _step_epochs(cfg: AblationConfig, c: int) -> int:
    return cfg.distill_epochs + c * cfg.dpo_epochs


def _policy_rel(out: str, name: str, seed: int) -> str:
    return os.path.relpath(os.path.join(A._run_dir(out, name, seed), "distill", "policy.pt"), out)


def _job(cfg: AblationConfig, out: str, kind: str, c: int, seed: int, variant: str = "control") -> Dict[str, Any]:
    """A job: ``kind`` 'step' (step c of the start chain) or 'dpo' (``variant`` from step c)."""
    fp = _sha([cfg.run_fingerprint(), "converged"])  # its runs are scored on more splits than the fixed protocol's
    if kind == "step" and c == 0:
        return dict(key=("unified", seed), variant="unified", seed=seed, kw={"fingerprint": fp})
    if kind == "step":
        init, name, base = _policy_rel(out, _step_name(c - 1), seed), _step_name(c), _step_epochs(cfg, c - 1)
        variant = "control"
    else:
        init, name, base = _policy_rel(out, _step_name(c), seed), variant, _step_epochs(cfg, c)
    kw = {"run_name": name, "init_policy": init, "base_epochs": base, "fingerprint": _sha([fp, init])}
    return dict(key=(name, seed), variant=variant, seed=seed, kw=kw)


class _Plan:
    """Which runs the protocol needs, given the results so far (the plateau decision is made on val)."""

    def __init__(self, cfg: AblationConfig):
        self.cfg = cfg
        self.max_step = (cfg.max_start_epochs - cfg.distill_epochs) // cfg.dpo_epochs + 1  # the cap's control
        self.dpo_variants = [v for v in cfg.variants if v != "control"]

    def val(self, results, c: int) -> Optional[List[float]]:
        vals = [results.get((_step_name(c), s)) for s in range(self.cfg.seeds)]
        return None if any(v is None for v in vals) else [v["val"]["all"]["PDMS"] for v in vals]

    def decision(self, results) -> Tuple[Optional[int], bool]:
        """(start step, capped) once decidable, else (None, False)."""
        trace: List[List[float]] = []
        for c in range(self.max_step + 1):
            v = self.val(results, c)
            if v is None:
                break
            trace.append(v)
        c = plateau_step(trace, self.cfg.plateau_tol)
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
            done = [c for c in range(self.max_step + 1) if (_step_name(c), s) in results]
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
        if A.run_complete(out, name, s, sp["kw"]["fingerprint"]):
            return A._read_json(os.path.join(A._run_dir(out, name, s), A.RESULT))
        return None

    def call(sp):
        return (A._run_job, out, cd, sp["variant"], sp["seed"], *_args(sp))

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
        if A._EX is None:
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
            running[A._EX.submit(fn, *a)] = (sp["key"], time.perf_counter())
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
    if cfg.workers <= 1:
        return _run(cfg, out)
    A._EX = A._executor(cfg.workers)
    try:
        return _run(cfg, out)
    finally:
        A._EX.shutdown(wait=True, cancel_futures=True)
        A._EX = None


def _run(cfg: AblationConfig, out: str) -> Dict[str, Any]:
    t_all = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    timings = A._read_json(os.path.join(out, "timings.json")) or {}
    vocab = A.prepare_data(cfg, out, timings)
    families = _replication(cfg, out, vocab, timings)
    atomic_write_json(os.path.join(out, "timings.json"), timings, indent=1)
    extra = {REPLICATION: families} if families else None
    _log(f"runs: start chain (plateau tol {cfg.plateau_tol:g} on val), then {len(cfg.variants) - 1} DPO variants")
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


# ============================================================================================ tables
def _scores(out: str, name: str, seed: int, split: str) -> Dict[str, Tuple[str, float]]:
    import pandas as pd

    df = pd.read_csv(os.path.join(A._run_dir(out, name, seed), f"scores_{split}.csv"))
    return {t: (f, float(p)) for t, f, p in zip(df["token"], df["family"], df["PDMS"])}


def _pairs(
    out: str, a: str, b: str, seeds: int, split: str, family: Optional[str] = None, unsafe: bool = False
) -> np.ndarray:
    """(S, M) per-scene PDMS of run ``a`` minus run ``b`` (same seed), on ``split`` (optionally one family);
    ``unsafe``: the difference of the unsafe indicators (PDMS < tau) instead."""
    f = (lambda p: float(p < A.UNSAFE_TAU)) if unsafe else (lambda p: p)  # noqa: E731
    rows = []
    for s in range(seeds):
        x, y = _scores(out, a, s, split), _scores(out, b, s, split)
        if sorted(x) != sorted(y):
            raise ValueError(f"{out}: runs {a} and {b} of seed {s} were not scored on the same {split} scenes")
        toks = sorted(t for t in x if family is None or x[t][0] == family)
        rows.append([f(x[t][1]) - f(y[t][1]) for t in toks])
    return np.asarray(rows)


#: paired contrasts between the DPO variants (same start, same seed): the paper's Table 4 ordering
CONTRASTS = (("dpo_imitation", "dpo_distance"), ("dpo_imitation", "dpo_vanilla"), ("dpo_distance", "dpo_vanilla"))


def summarize_converged(cfg: AblationConfig, out: str, state: Dict[str, Any], timings: Dict[str, float]) -> Dict:
    """Everything the report needs, as plain JSON: see the module docstring (step 4)."""
    res, start = state["results"], state["start"]
    S = cfg.seeds
    start_name, ctl_name = _step_name(start), _step_name(start + 1)
    splits = [sp for sp in EVAL_SPLITS if sp in res[(start_name, 0)]]
    runs = {"start": start_name, "control": ctl_name, **{v: v for v in cfg.variants if v != "control"}}
    table: Dict[str, Dict] = {}
    for label, name in runs.items():
        table[label] = {
            sp: {
                "PDMS": [res[(name, s)][sp]["all"]["PDMS"] for s in range(S)],
                "unsafe": [res[(name, s)][sp]["all"]["unsafe"] for s in range(S)],
                "family": {
                    f: [res[(name, s)][sp][f]["PDMS"] for s in range(S)] for f in res[(name, 0)][sp] if f != "all"
                },
            }
            for sp in splits
        }
    paired: Dict[str, Dict] = {}
    comparisons = [("control", ctl_name, start_name)] + [(v, v, ctl_name) for v in cfg.variants if v != "control"]
    fams = sorted({f for f, _ in _scores(out, start_name, 0, "test").values()})
    for label, a, b in comparisons:
        paired[label] = {sp: summarize_pairs(_pairs(out, a, b, S, sp), cfg.target_effect).to_dict() for sp in splits}
        for sp in ("test", REPLICATION):
            if sp in splits:
                paired[label][f"{sp}_family"] = {
                    f: summarize_pairs(_pairs(out, a, b, S, sp, f), cfg.target_effect, n_boot=500).to_dict()
                    for f in fams
                }
    for label, a, b in comparisons:  # the unsafe share, paired the same way
        paired[label]["unsafe"] = {
            sp: summarize_pairs(_pairs(out, a, b, S, sp, unsafe=True), cfg.target_effect, n_boot=1000).to_dict()
            for sp in splits
        }
    contrasts = {
        f"{a} − {b}": {sp: summarize_pairs(_pairs(out, a, b, S, sp), cfg.target_effect).to_dict() for sp in splits}
        for a, b in CONTRASTS
        if a in cfg.variants and b in cfg.variants
    }
    trace = []
    for c in range(state["max_step"] + 1):
        vals = [res.get((_step_name(c), s)) for s in range(S)]
        if any(v is None for v in vals):
            break
        trace.append(
            {
                "step": _step_name(c),
                "epochs": _step_epochs(cfg, c),
                "val": [v["val"]["all"]["PDMS"] for v in vals],
                "test": [v["test"]["all"]["PDMS"] for v in vals],
                "diagnostics": [v.get("diagnostics", {}).get("val") for v in vals],
            }
        )
    diag = {"start": [res[(start_name, s)].get("diagnostics", {}).get("val") for s in range(S)]}
    for label, name in runs.items():
        if label != "start":
            diag[label] = [res[(name, s)].get("diagnostics", {}).get("val") for s in range(S)]
    heldout = {
        v: [res[(v, s)]["dpo"]["heldout"] for s in range(S)]
        for v in cfg.variants
        if v != "control" and res[(v, 0)].get("dpo")
    }
    cost = {
        "timings": timings,
        "runs": {
            f"{k[0]}/seed{k[1]}": {"train": r["seconds"]["train"], "cpu": r["seconds"].get("cpu")}
            for k, r in sorted(res.items())
        },
    }
    return {
        "config": cfg.to_dict(),
        "start": {"step": start_name, "epochs": _step_epochs(cfg, start), "capped": state["capped"]},
        "control": {"step": ctl_name, "epochs": _step_epochs(cfg, start + 1)},
        "splits": splits,
        "table": table,
        "paired": paired,
        "contrasts": contrasts,
        "trace": trace,
        "diagnostics": diag,
        "heldout": heldout,
        "families": fams,
        "cost": cost,
        "scenes": {sp: res[(start_name, 0)][sp]["all"]["n"] for sp in splits},
    }


def _ms(v) -> str:
    v = np.asarray(v, float)
    return f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" if len(v) > 1 else f"{v.mean():.3f}"


def _ci(p: Dict) -> str:
    star = " *" if p["significant"] else ""
    return f"{p['mean']:+.4f} [{p['low']:+.4f}, {p['high']:+.4f}]{star}"


def converged_markdown(cfg: AblationConfig, s: Dict) -> str:
    """``converged.md``: configuration, plateau trace, tables per split, paired differences, diagnostics, costs."""
    sp = s["splits"]
    L = [f"# Safety DPO after converged distillation, preset `{cfg.name}`", "", "## Configuration", ""]
    L += ["| field | value |", "|---|---|"]
    conf = [
        (
            "suite",
            f"{cfg.suite_scenes} scenes, seed {cfg.suite_seed}; scenes per split: "
            + ", ".join(f"{k} {v}" for k, v in s["scenes"].items()),
        ),
        (
            "replication split",
            f"the test split of a {cfg.replication_suite_scenes}-scene suite of seed "
            f"{cfg.replication_suite_seed} (never trained on, never used for a choice)"
            if cfg.replication_suite_seed is not None
            else "none",
        ),
        ("vocabulary", f"N = {cfg.anchors}, k-means of {cfg.pool_trajectories} pool humans of seed {cfg.pool_seed}"),
        ("DPO samples", f"K = N / {cfg.dpo_sample_divisor} = {cfg.dpo_samples}"),
        (
            "start rule",
            f"unified ({cfg.distill_epochs} epochs), then cycles of {cfg.dpo_epochs} distillation epochs; "
            f"start = first step whose next cycle raises mean val PDMS by < {cfg.plateau_tol:g}; cap "
            f"{cfg.max_start_epochs} epochs",
        ),
        (
            "start",
            f"{s['start']['step']} ({s['start']['epochs']} epochs)"
            + (" — CAPPED, rule did not fire" if s["start"]["capped"] else ""),
        ),
        ("control", f"{s['control']['step']} ({s['control']['epochs']} epochs): one more cycle from the start"),
        ("DPO stage", f"{cfg.dpo_epochs} epochs from the start, the control's schedule and data order"),
        (
            "optimiser",
            f"AdamW lr {cfg.lr:g} / {cfg.dpo_lr:g}, wd {cfg.weight_decay:g}, {cfg.scheduler} per stage, "
            f"batch {cfg.batch_size}",
        ),
        ("seeds", f"{cfg.seeds}; mean ± sample std over seeds"),
        (
            "paired CI",
            "per-scene differences vs the control (same start, same seed); two-level bootstrap (seeds, "
            "scenes), 2,000 draws, 95 % percentile; * = excludes 0",
        ),
        ("MDE", f"minimum detectable effect at 80 % power, two-sided 5 %; target {cfg.target_effect:g}"),
    ]
    L += [f"| {k} | {v} |" for k, v in conf] + [""]
    L += ["## Start rule trace (val PDMS, mean ± std over seeds; test shown, never used)", ""]
    L += ["| step | epochs | val | Δ val vs previous | test | max prob | entropy |", "|---|---|---|---|---|---|---|"]
    prev = None
    for t in s["trace"]:
        m = float(np.mean(t["val"]))
        d = [x for x in t["diagnostics"] if x]
        mp = f"{np.mean([x['max_prob'] for x in d]):.4f}" if d else "—"
        en = f"{np.mean([x['entropy'] for x in d]):.2f}" if d else "—"
        L.append(
            f"| {t['step']} | {t['epochs']} | {_ms(t['val'])} | "
            f"{'—' if prev is None else f'{m - prev:+.4f}'} | {_ms(t['test'])} | {mp} | {en} |"
        )
        prev = m
    L += ["", "## PDMS per split (mean ± std over seeds) and unsafe share (test)", ""]
    L += ["| run | " + " | ".join(sp) + " | unsafe (test) |", "|---|" + "---|" * (len(sp) + 1)]
    for label, t in s["table"].items():
        L.append(f"| {label} | " + " | ".join(_ms(t[x]["PDMS"]) for x in sp) + f" | {_ms(t['test']['unsafe'])} |")
    L += ["", "## Paired differences vs the control: mean [95 % CI] (control row: control − start)", ""]
    L += ["| comparison | " + " | ".join(sp) + " | MDE (test) | changed (test) |", "|---|" + "---|" * (len(sp) + 2)]
    for label, p in s["paired"].items():
        name = "control − start" if label == "control" else f"{label} − control"
        L.append(
            f"| {name} | "
            + " | ".join(_ci(p[x]) for x in sp)
            + f" | {p['test']['mde']:.4f} | {p['test']['changed']:.2f} |"
        )
    L += ["", "Unsafe share (PDMS < τ), paired the same way: mean difference of the per-scene indicator [95 % CI]:", ""]
    L += ["| comparison | " + " | ".join(sp) + " |", "|---|" + "---|" * len(sp)]
    for label, p in s["paired"].items():
        name = "control − start" if label == "control" else f"{label} − control"
        L.append(f"| {name} | " + " | ".join(_ci(p["unsafe"][x]) for x in sp) + " |")
    if s.get("contrasts"):
        L += ["", "Between the rejection rules (same start and seed), PDMS mean [95 % CI]:", ""]
        L += ["| contrast | " + " | ".join(sp) + " |", "|---|" + "---|" * len(sp)]
        for label, p in s["contrasts"].items():
            L.append(f"| {label} | " + " | ".join(_ci(p[x]) for x in sp) + " |")
    for x in ("test", REPLICATION):
        if x not in sp:
            continue
        L += ["", f"Per family ({x}), paired difference mean [95 % CI]:", ""]
        L += ["| comparison | " + " | ".join(s["families"]) + " |", "|---|" + "---|" * len(s["families"])]
        for label, p in s["paired"].items():
            L.append(f"| {label} | " + " | ".join(_ci(p[f"{x}_family"][f]) for f in s["families"]) + " |")
    for x in ("test", REPLICATION):
        if x not in sp:
            continue
        L += ["", f"PDMS per family ({x}, mean ± std over seeds):", ""]
        L += ["| run | " + " | ".join(s["families"]) + " |", "|---|" + "---|" * len(s["families"])]
        for label, t in s["table"].items():
            L.append(f"| {label} | " + " | ".join(_ms(t[x]["family"][f]) for f in s["families"]) + " |")
    if s["heldout"]:
        L += ["", "## Safety DPO held-out pairs (val, against the start), end of the stage (mean over seeds)", ""]
        L += [
            "| variant | pref. accuracy | margin β·Δ | Δ log π(chosen) | Δ log π(rejected) |",
            "|---|---|---|---|---|",
        ]
        for v, hs in s["heldout"].items():
            vals = [np.mean([h[k][-1] for h in hs if h.get(k)]) for k in A.HELDOUT_KEYS]
            L.append(f"| {v} | " + " | ".join(f"{x:.3f}" for x in vals) + " |")
    L += [
        "",
        "## Power (test)",
        "",
        "| comparison | per-scene paired std | SE naive | SE bootstrap | MDE | "
        f"pairs for {cfg.target_effect:g} | per seed |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, p in s["paired"].items():
        t = p["test"]
        L.append(
            f"| {label} | {t['sd_scene']:.3f} | {t['se_naive']:.4f} | {t['se_boot']:.4f} | {t['mde']:.4f} | "
            f"{t['n_for_effect']} | " + ", ".join(f"{x:+.3f}" for x in t["per_seed"]) + " |"
        )
    L += [
        "",
        "## Sharpness and pair-touch rate (val; mean over seeds)",
        "",
        "`touch` = share of the scenes with an unsafe decision whose pair rejects exactly that decision.",
        "",
        "| policy | max prob | entropy [nats] | unsafe decisions | touch imitation | touch distance | touch vanilla "
        "| touch mode |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, ds in s["diagnostics"].items():
        ds = [d for d in ds if d]
        if not ds:
            continue
        f = lambda k: np.nanmean([d[k] for d in ds])  # noqa: E731
        g = lambda r: np.nanmean([d[r]["touch"] for d in ds])  # noqa: E731
        L.append(
            f"| {label} | {f('max_prob'):.4f} | {f('entropy'):.2f} | {f('unsafe_decisions'):.3f} | "
            f"{g('imitation'):.3f} | {g('distance'):.3f} | {g('vanilla'):.3f} | {g('mode'):.3f} |"
        )
    c = s["cost"]
    L += [
        "",
        "## Cost",
        "",
        "Data and protocol steps [s wall]: " + ", ".join(f"{k} {v:.0f}" for k, v in c["timings"].items()),
        "",
    ]
    tr = [r["train"] for r in c["runs"].values()]
    cpu = [r["cpu"] for r in c["runs"].values() if r["cpu"] is not None]
    L.append(
        f"{len(tr)} runs: train {np.sum(tr):.0f} s wall summed (mean {np.mean(tr):.0f} s), CPU {np.sum(cpu):.0f} s."
    )
    return "\n".join(L) + "\n"


def read_summary(out: str) -> Dict[str, Any]:
    with open(os.path.join(out, "converged.json")) as fh:
        return json.load(fh)
