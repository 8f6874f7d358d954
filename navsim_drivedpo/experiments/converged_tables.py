"""The tables of the ``dpo-converged`` protocol (experiments/converged.py, step 4; docs/ablation.md).

:func:`summarize_converged` gathers everything as plain JSON (``converged.json``, with the per-seed values):
per split (train, val, test, replication) mean ± std over seeds; per-scene paired differences variant − control
(same start and seed) with a two-level bootstrap 95 % interval over seeds and scenes and the minimum detectable
effect (experiments/paired_stats.py); the control's gain over the start; per family; the unsafe share; sharpness
and the pair-touch rate of the start and of every DPO policy (training/pair_diagnostics.py, val); the plateau
trace; the costs. :func:`converged_markdown` renders it (``converged.md``, the configuration next to every table).
"""

from __future__ import annotations

import json
import os
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from .ablation_config import AblationConfig
from .ablation_runs import HELDOUT_KEYS, UNSAFE_TAU, run_dir
from .paired_stats import summarize_pairs

__all__ = [
    "REPLICATION",
    "EVAL_SPLITS",
    "CONTRASTS",
    "step_name",
    "step_epochs",
    "summarize_converged",
    "converged_markdown",
    "read_summary",
]

REPLICATION = "replication"
#: splits a converged run is scored on (replication only when configured)
EVAL_SPLITS = ("train", "val", "test", REPLICATION)
#: paired contrasts between the DPO variants (same start, same seed): the paper's Table 4 ordering
CONTRASTS = (("dpo_imitation", "dpo_distance"), ("dpo_imitation", "dpo_vanilla"), ("dpo_distance", "dpo_vanilla"))


def step_name(c: int) -> str:
    """The run name of step ``c`` of the start chain: ``unified`` (c = 0), then ``cycle<c>``."""
    return "unified" if c == 0 else f"cycle{c}"


def step_epochs(cfg: AblationConfig, c: int) -> int:
    """Distillation epochs behind step ``c``: ``distill_epochs`` + c cycles of ``dpo_epochs``."""
    return cfg.distill_epochs + c * cfg.dpo_epochs


def _scores(out: str, name: str, seed: int, split: str) -> Dict[str, Tuple[str, float]]:
    import pandas as pd

    df = pd.read_csv(os.path.join(run_dir(out, name, seed), f"scores_{split}.csv"))
    return {t: (f, float(p)) for t, f, p in zip(df["token"], df["family"], df["PDMS"])}


def _pairs(
    out: str, a: str, b: str, seeds: int, split: str, family: Optional[str] = None, unsafe: bool = False
) -> np.ndarray:
    """(S, M) per-scene PDMS of run ``a`` minus run ``b`` (same seed), on ``split`` (optionally one family);
    ``unsafe``: the difference of the unsafe indicators (PDMS < tau) instead."""
    f = (lambda p: float(p < UNSAFE_TAU)) if unsafe else (lambda p: p)  # noqa: E731
    rows = []
    for s in range(seeds):
        x, y = _scores(out, a, s, split), _scores(out, b, s, split)
        if sorted(x) != sorted(y):
            raise ValueError(f"{out}: runs {a} and {b} of seed {s} were not scored on the same {split} scenes")
        toks = sorted(t for t in x if family is None or x[t][0] == family)
        rows.append([f(x[t][1]) - f(y[t][1]) for t in toks])
    return np.asarray(rows)


def _table(res: Dict, runs: Dict[str, str], S: int, splits: List[str]) -> Dict[str, Dict]:
    """{label: {split: {'PDMS': [per seed], 'unsafe': [per seed], 'family': {family: [per seed]}}}}."""
    return {
        label: {
            sp: {
                "PDMS": [res[(name, s)][sp]["all"]["PDMS"] for s in range(S)],
                "unsafe": [res[(name, s)][sp]["all"]["unsafe"] for s in range(S)],
                "family": {
                    f: [res[(name, s)][sp][f]["PDMS"] for s in range(S)] for f in res[(name, 0)][sp] if f != "all"
                },
            }
            for sp in splits
        }
        for label, name in runs.items()
    }


def _paired(cfg: AblationConfig, out: str, comparisons, fams: List[str], splits: List[str]) -> Dict[str, Dict]:
    """Per comparison (label, a, b): the paired PDMS differences a − b per split, per family (test, replication)
    and of the unsafe indicator per split (paired_stats.summarize_pairs as dicts)."""
    S, paired = cfg.seeds, {}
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
    return paired


def _trace(cfg: AblationConfig, res: Dict, max_step: int) -> List[Dict]:
    """The start chain's steps that every seed finished: val and test PDMS per seed, the val diagnostics."""
    trace = []
    for c in range(max_step + 1):
        vals = [res.get((step_name(c), s)) for s in range(cfg.seeds)]
        if any(v is None for v in vals):
            break
        trace.append(
            {
                "step": step_name(c),
                "epochs": step_epochs(cfg, c),
                "val": [v["val"]["all"]["PDMS"] for v in vals],
                "test": [v["test"]["all"]["PDMS"] for v in vals],
                "diagnostics": [v.get("diagnostics", {}).get("val") for v in vals],
            }
        )
    return trace


def summarize_converged(cfg: AblationConfig, out: str, state: Dict[str, Any], timings: Dict[str, float]) -> Dict:
    """Everything the report needs, as plain JSON: see the module docstring."""
    res, start = state["results"], state["start"]
    S = cfg.seeds
    start_name, ctl_name = step_name(start), step_name(start + 1)
    splits = [sp for sp in EVAL_SPLITS if sp in res[(start_name, 0)]]
    runs = {"start": start_name, "control": ctl_name, **{v: v for v in cfg.variants if v != "control"}}
    comparisons = [("control", ctl_name, start_name)] + [(v, v, ctl_name) for v in cfg.variants if v != "control"]
    fams = sorted({f for f, _ in _scores(out, start_name, 0, "test").values()})
    paired = _paired(cfg, out, comparisons, fams, splits)
    contrasts = {
        f"{a} − {b}": {sp: summarize_pairs(_pairs(out, a, b, S, sp), cfg.target_effect).to_dict() for sp in splits}
        for a, b in CONTRASTS
        if a in cfg.variants and b in cfg.variants
    }
    diag = {label: [res[(name, s)].get("diagnostics", {}).get("val") for s in range(S)] for label, name in runs.items()}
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
        "start": {"step": start_name, "epochs": step_epochs(cfg, start), "capped": state["capped"]},
        "control": {"step": ctl_name, "epochs": step_epochs(cfg, start + 1)},
        "splits": splits,
        "table": _table(res, runs, S, splits),
        "paired": paired,
        "contrasts": contrasts,
        "trace": _trace(cfg, res, state["max_step"]),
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


def _configuration(cfg: AblationConfig, s: Dict) -> List[str]:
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
            + (
                f"start = first step whose next cycle raises mean val PDMS by < {cfg.plateau_tol:g}; cap "
                f"{cfg.max_start_epochs} epochs"
                if cfg.start_rule == "plateau"
                else f"start = the last step within the cap of {cfg.max_start_epochs} epochs (start_rule: cap)"
            ),
        ),
        (
            "start",
            f"{s['start']['step']} ({s['start']['epochs']} epochs)"
            + (" — CAPPED, rule did not fire" if s["start"]["capped"] and cfg.start_rule == "plateau" else ""),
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
    return ["## Configuration", "", "| field | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in conf] + [""]


def _trace_table(s: Dict) -> List[str]:
    L = ["## Start rule trace (val PDMS, mean ± std over seeds; test shown, never used)", ""]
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
    return L


def _split_tables(s: Dict) -> List[str]:
    """PDMS per split, the paired differences vs the control (PDMS and unsafe share), the contrasts."""
    sp = s["splits"]
    L = ["", "## PDMS per split (mean ± std over seeds) and unsafe share (test)", ""]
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
    return L


def _family_tables(s: Dict) -> List[str]:
    """Per family (test, replication): the paired differences, then the PDMS per run."""
    sp, fams, L = s["splits"], s["families"], []
    for x in ("test", REPLICATION):
        if x not in sp:
            continue
        L += ["", f"Per family ({x}), paired difference mean [95 % CI]:", ""]
        L += ["| comparison | " + " | ".join(fams) + " |", "|---|" + "---|" * len(fams)]
        for label, p in s["paired"].items():
            L.append(f"| {label} | " + " | ".join(_ci(p[f"{x}_family"][f]) for f in fams) + " |")
    for x in ("test", REPLICATION):
        if x not in sp:
            continue
        L += ["", f"PDMS per family ({x}, mean ± std over seeds):", ""]
        L += ["| run | " + " | ".join(fams) + " |", "|---|" + "---|" * len(fams)]
        for label, t in s["table"].items():
            L.append(f"| {label} | " + " | ".join(_ms(t[x]["family"][f]) for f in fams) + " |")
    return L


def _heldout_and_power(cfg: AblationConfig, s: Dict) -> List[str]:
    L: List[str] = []
    if s["heldout"]:
        L += ["", "## Safety DPO held-out pairs (val, against the start), end of the stage (mean over seeds)", ""]
        L += [
            "| variant | pref. accuracy | margin β·Δ | Δ log π(chosen) | Δ log π(rejected) |",
            "|---|---|---|---|---|",
        ]
        for v, hs in s["heldout"].items():
            vals = [np.mean([h[k][-1] for h in hs if h.get(k)]) for k in HELDOUT_KEYS]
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
    return L


def _sharpness_and_cost(s: Dict) -> List[str]:
    L = [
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
    return L


def converged_markdown(cfg: AblationConfig, s: Dict) -> str:
    """``converged.md``: configuration, plateau trace, tables per split, paired differences, diagnostics, costs."""
    L = [f"# Safety DPO after converged distillation, preset `{cfg.name}`", ""]
    L += _configuration(cfg, s)
    L += _trace_table(s)
    L += _split_tables(s)
    L += _family_tables(s)
    L += _heldout_and_power(cfg, s)
    L += _sharpness_and_cost(s)
    return "\n".join(L) + "\n"


def read_summary(out: str) -> Dict[str, Any]:
    """The ``converged.json`` of a finished protocol in ``out``."""
    with open(os.path.join(out, "converged.json")) as fh:
        return json.load(fh)
