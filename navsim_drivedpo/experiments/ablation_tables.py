"""Step 7 of the fixed ablation protocol: the tables (docs/ablation.md).

``ablation.csv`` (every run × split × family, plus the reference rows), ``ablation_summary.csv`` (mean and std
over seeds) and ``ablation.md`` (configuration next to the tables: main table, per-family tables, vocabulary
coverage, Safety DPO diagnostics, costs).
"""

from __future__ import annotations

import json
import os
from typing import Dict, List

import numpy as np

from ..common.atomic import atomic_write_text
from .ablation_config import VARIANT_NAMES, VARIANTS, AblationConfig
from .ablation_data import SPLITS, anchor_distances, load_features
from .ablation_runs import HELDOUT_KEYS, METRICS, UNSAFE_TAU

__all__ = ["REFERENCES", "write_tables", "summarize", "mean_std"]

REFERENCES = (("pdm_closed", "PDM-Closed (privileged)"), ("human", "human (privileged)"))


def _vocab_stats(out: str, vocab_path: str) -> Dict[str, Dict[str, float]]:
    from ..anchors.vocabulary import load_vocabulary

    v = load_vocabulary(vocab_path)
    stats = {}
    for split in SPLITS:
        _, _, targs = load_features(out, split)
        d = anchor_distances(v, targs["trajectory"].numpy())
        stats[split] = {"mean": float(d.mean()), "median": float(np.median(d)), "n": int(len(d))}
    return stats


def _rows(cfg: AblationConfig, results: Dict, refs: Dict) -> List[Dict]:
    """One row per run × split × family (table order), then the references' test rows (REFERENCES order)."""
    rows = []
    for (v, s), r in sorted(results.items(), key=lambda kv: (VARIANT_NAMES.index(kv[0][0]), kv[0][1])):
        if v not in cfg.variants:
            continue
        for split in SPLITS:
            for fam, m in r[split].items():
                rows.append(
                    {
                        "variant": v,
                        "seed": s,
                        "split": split,
                        "family": fam,
                        "epochs": r["epochs"]["total"],
                        "w1": r["w1"],
                        "w2": r["w2"],
                        "N": r["N"],
                        "K": r["K"],
                        **m,
                    }
                )
    # the references in REFERENCES order, not in the order their parallel jobs happened to finish
    for name in [n for n, _ in REFERENCES if n in refs]:
        for fam, m in refs[name]["test"].items():
            rows.append({"variant": name, "seed": -1, "split": "test", "family": fam, **m})
    return rows


def write_tables(cfg: AblationConfig, out: str, results: Dict, refs: Dict, vocab: str, timings: Dict[str, float]):
    """Write ``ablation.csv``, ``ablation_summary.csv`` and ``ablation.md`` into ``out`` (and print the latter);
    returns the per-run table (pandas DataFrame)."""
    import pandas as pd

    df = pd.DataFrame(_rows(cfg, results, refs))
    df.to_csv(os.path.join(out, "ablation.csv.tmp"), index=False)
    os.replace(os.path.join(out, "ablation.csv.tmp"), os.path.join(out, "ablation.csv"))
    cols = [m for m, _, _ in METRICS]
    summ = df.groupby(["variant", "split", "family"], sort=False)[cols].agg(["mean", "std"])
    summ.columns = [f"{a}_{b}" for a, b in summ.columns]
    summ["seeds"] = df.groupby(["variant", "split", "family"], sort=False)["seed"].nunique()
    atomic_write_text(os.path.join(out, "ablation_summary.csv"), summ.reset_index().to_csv(index=False))
    vstats = _vocab_stats(out, vocab)
    text = summarize(cfg, df, results, vstats, timings)
    atomic_write_text(os.path.join(out, "ablation.md"), text)
    print(text)
    return df


def mean_std(vals) -> str:
    """``mean ± sample std`` at 3 decimals (the mean alone for one value, ``—`` for none)."""
    vals = np.asarray(list(vals), dtype=float)
    if len(vals) == 0:
        return "—"
    if len(vals) == 1:
        return f"{vals[0]:.3f}"
    return f"{vals.mean():.3f} ± {vals.std(ddof=1):.3f}"


_ms = mean_std


def _configuration(cfg: AblationConfig, vstats: Dict, timings: Dict[str, float]) -> List[str]:
    n_tr, n_va, n_te = vstats["train"]["n"], vstats["val"]["n"], vstats["test"]["n"]
    train_eval = (
        f"{cfg.train_eval_scenes} of {n_tr} (fixed, evenly spaced in token order)"
        if cfg.train_eval_scenes and cfg.train_eval_scenes < n_tr
        else f"all {n_tr}"
    )
    conf = [
        (
            "suite",
            f"{cfg.suite_scenes} scenes, seed {cfg.suite_seed}: {n_tr} train / {n_va} val / {n_te} test (70/15/15 per "
            "family)",
        ),
        (
            "vocabulary",
            f"N = {cfg.anchors}, k-means (seed {cfg.kmeans_seed}) of {cfg.pool_trajectories} human drives of seed "
            f"{cfg.pool_seed} "
            f"(disjoint from every evaluated scene)",
        ),
        ("DPO samples", f"K = N / {cfg.dpo_sample_divisor} = {cfg.dpo_samples}"),
        (
            "epochs",
            f"distillation {cfg.distill_epochs}, then a second stage of {cfg.dpo_epochs} from the unified policy: "
            f"Safety DPO, or distillation for the control (same schedule, optimiser, data order; total "
            f"{cfg.distill_epochs + cfg.dpo_epochs})",
        ),
        (
            "optimiser",
            f"AdamW, lr {cfg.lr:g} (second stage {cfg.dpo_lr:g}), weight decay {cfg.weight_decay:g}, {cfg.scheduler} "
            f"schedule per stage, batch {cfg.batch_size}, BatchNorm frozen in the second stage",
        ),
        ("unified target", f"w1 = {cfg.unified_w1:g}, w2 = {cfg.unified_w2:g}"),
        ("seeds", f"{cfg.seeds} (0 .. {cfg.seeds - 1}); mean ± sample std over seeds"),
        (
            "model",
            f"{os.path.relpath(cfg.agent, os.getcwd()) if os.path.isabs(cfg.agent) else cfg.agent}"
            + (f", overrides {json.dumps(cfg.agent_overrides)}" if cfg.agent_overrides else ""),
        ),
        ("train PDMS", train_eval),
        ("evaluation", "selected anchor's cache row (= our PDM scorer); references with evaluate_agent"),
        ("processes", f"{cfg.workers} x 1 torch thread"),
        ("wall time", ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())),
    ]
    return ["## Configuration", "", "| field | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in conf] + [""]


def _coverage(vstats: Dict) -> List[str]:
    L = [
        "## Vocabulary coverage",
        "",
        "Nearest-anchor distance to the human: min over anchors of the mean xy distance over the 8 poses (0.5 .. 4 s) "
        "[m].",
        "",
        "| split | mean | median | scenes |",
        "|---|---|---|---|",
    ]
    return (
        L + [f"| {s} | {vstats[s]['mean']:.3f} | {vstats[s]['median']:.3f} | {vstats[s]['n']} |" for s in SPLITS] + [""]
    )


def _results(df, order: List[str]) -> List[str]:
    """The main table (test metrics, unsafe share, val and train PDMS, epochs, seeds) and the per-family tables."""
    labels = {v: f"{v} ({p}: {s})" for v, p, s in VARIANTS}
    labels.update(dict(REFERENCES))
    cols = [m for m, _, _ in METRICS]
    allrows = df[df["family"] == "all"]
    L = [
        "## Results (test split; val and train PDMS beside it)",
        "",
        f"`unsafe`: share of scenes whose selected anchor has PDMS < {UNSAFE_TAU:g}.",
        "",
        "| variant | " + " | ".join(cols) + " | unsafe | val PDMS | train PDMS | epochs | seeds |",
        "|---|" + "---|" * (len(cols) + 5),
    ]
    for v in order:
        te = allrows[(allrows["variant"] == v) & (allrows["split"] == "test")]
        if te.empty:
            continue
        tr = allrows[(allrows["variant"] == v) & (allrows["split"] == "train")]
        va = allrows[(allrows["variant"] == v) & (allrows["split"] == "val")]
        ep = te["epochs"].dropna().unique() if "epochs" in te else []
        L.append(
            f"| {labels[v]} | " + " | ".join(_ms(te[c]) for c in cols) + f" | {_ms(te['unsafe'])} | "
            f"{_ms(va['PDMS'])} | {_ms(tr['PDMS'])} | "
            f"{int(ep[0]) if len(ep) else '—'} | {te['seed'].nunique() if v in VARIANT_NAMES else '—'} |"
        )
    fams = sorted(set(df["family"]) - {"all"})
    for split in SPLITS:
        L += [
            "",
            f"PDMS per family ({split} split, mean ± std over seeds):",
            "",
            "| variant | " + " | ".join(fams) + " |",
            "|---|" + "---|" * len(fams),
        ]
        for v in order:
            sub = df[(df["variant"] == v) & (df["split"] == split)]
            if sub.empty:
                continue
            L.append(f"| {v} | " + " | ".join(_ms(sub[sub["family"] == f]["PDMS"]) for f in fams) + " |")
    return L


def _dpo_sections(cfg: AblationConfig, results: Dict) -> List[str]:
    """The Safety DPO training pairs per epoch and the held-out pairs at the end of the stage, per run."""
    L: List[str] = []
    dpo = [(k, r) for k, r in sorted(results.items()) if r.get("dpo") and k[0] in cfg.variants]
    if dpo:
        L += [
            "",
            "## Safety DPO training pairs: preference accuracy / reward margin per epoch (mean over steps)",
            "",
            "| variant | seed | accuracy | margin |",
            "|---|---|---|---|",
        ]
        for (v, s), r in dpo:
            L.append(
                f"| {v} | {s} | "
                + ", ".join(f"{a:.3f}" for a in r["dpo"]["preference_accuracy"])
                + " | "
                + ", ".join(f"{m:.4f}" for m in r["dpo"]["reward_margin"])
                + " |"
            )
    held = [(k, r["dpo"]["heldout"]) for k, r in dpo if r["dpo"].get("heldout", {}).get("heldout_pref_acc")]
    if held:
        L += [
            "",
            "## Safety DPO held-out pairs (val, against the stage-start policy), at the end of the stage",
            "",
            "| variant | seed | pref. accuracy | margin β·Δ | Δ log π(chosen) | Δ log π(rejected) |",
            "|---|---|---|---|---|---|",
        ]
        for (v, s), h in held:
            L.append(f"| {v} | {s} | " + " | ".join(f"{h[k][-1]:.3f}" for k in HELDOUT_KEYS) + " |")
    return L


def summarize(cfg: AblationConfig, df, results: Dict, vstats: Dict, timings: Dict[str, float]) -> str:
    """``ablation.md``: configuration, main table, per-family tables, vocabulary distances, DPO diagnostics, costs."""
    L = [f"# Ablation, preset `{cfg.name}`", ""]
    L += _configuration(cfg, vstats, timings)
    L += _coverage(vstats)
    L += _results(df, [v for v in cfg.variants] + [n for n, _ in REFERENCES])
    L += _dpo_sections(cfg, results)
    secs = [r["seconds"]["train"] for r in results.values() if r]
    if secs:
        cpu = [r["seconds"].get("cpu", float("nan")) for r in results.values() if r]
        L += [
            "",
            f"Per-run training time: mean {np.mean(secs):.0f} s, max {np.max(secs):.0f} s wall; CPU (train + evaluate) "
            f"mean {np.nanmean(cpu):.0f} s, total {np.nansum(cpu):.0f} s (1 torch thread each).",
        ]
    return "\n".join(L) + "\n"
