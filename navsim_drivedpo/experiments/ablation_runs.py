"""Steps 5-6 of the ablation protocols: one (variant, seed) run trained (or resumed), evaluated and written to
``runs/seed<S>/<variant>/result.json`` atomically, and the privileged reference rows (docs/ablation.md).

A policy's output is one vocabulary anchor, so its PDM sub-scores on a scene are the cache row of that anchor
(exactly the scorer's result; ``tests/experiments`` checks it against ``evaluate_agent``). A complete result with
the same configuration fingerprint is skipped on rerun; a run folder of another fingerprint is wiped and redone;
a killed run resumes after its last complete epoch.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..common.atomic import atomic_write_json, atomic_write_text
from ..scoring.metric_sets import SCORE_COLUMN, SCORE_TARGET, TAU
from ..scoring.metric_sets import V1_1 as _MS
from .ablation_config import FROM_UNIFIED, AblationConfig
from .ablation_data import SPLITS, load_features, manifest, read_json, train_dataset

__all__ = [
    "METRICS",
    "UNSAFE_TAU",
    "RESULT",
    "HELDOUT_KEYS",
    "run_dir",
    "run_complete",
    "run_job",
    "ref_job",
    "evaluate_run",
    "aggregate",
]

#: (short name, score-target key, NAVSIM csv column) of the PDMS inputs and the PDMS (scoring.metric_sets)
METRICS = tuple((_MS.short_name(m), f"score_{m}", _MS.navsim_names[m]) for m in _MS.reported) + (
    (_MS.short_name(SCORE_COLUMN), SCORE_TARGET, SCORE_COLUMN),
)
#: a selected anchor with PDMS below this is an "unsafe choice" (Safety DPO's tau): the ``unsafe`` column
UNSAFE_TAU = TAU
RESULT = "result.json"
#: the trainer's held-out DPO diagnostics (training/trainer.py HeldoutPairs), as logged in metrics.jsonl
HELDOUT_KEYS = ("heldout_pref_acc", "heldout_margin", "heldout_dlogp_chosen", "heldout_dlogp_rejected")


def run_dir(out: str, variant: str, seed: int) -> str:
    """The folder of run ``variant`` (or a converged step's name) of ``seed``: ``out/runs/seed<S>/<variant>``."""
    return os.path.join(out, "runs", f"seed{seed}", variant)


def run_complete(out: str, variant: str, seed: int, fingerprint: str) -> bool:
    """Whether the run has a result.json written with ``fingerprint``."""
    r = read_json(os.path.join(run_dir(out, variant, seed), RESULT))
    return bool(r) and r.get("fingerprint") == fingerprint


def _variant_setup(cfg: AblationConfig, variant: str) -> Tuple[Dict[str, Any], str, Optional[str]]:
    """(agent overrides, trainer stage, loss override) of a variant."""
    ov = {k: v for k, v in cfg.agent_overrides.items()}
    sd = dict(ov.get("safety_dpo") or {})
    sd["num_samples"] = cfg.dpo_samples
    dist = dict(ov.get("distillation") or {})
    if variant == "imitation":
        dist.update(w1=1.0, w2=0.0)
    elif variant == "rule":
        dist.update(w1=0.0, w2=1.0)
    else:
        dist.update(w1=cfg.unified_w1, w2=cfg.unified_w2)
    if variant == "unified_xyth":
        dist.update(use_heading=True, heading_weight=cfg.heading_weight)
    stage, loss_override = "distill", None
    if variant == "score":
        loss_override = "score"
    elif variant.startswith("dpo_"):
        stage = "dpo"
        sd["rejection"] = variant[len("dpo_") :]
    ov["distillation"] = dist
    ov["safety_dpo"] = sd
    return ov, stage, loss_override


def _epochs_in_log(path: str) -> int:
    n = 0
    if os.path.exists(path):
        with open(path) as fh:
            for line in fh:
                try:
                    n += bool(json.loads(line).get("epoch_end"))
                except json.JSONDecodeError:
                    pass
    return n


def _dpo_diagnostics(path: str) -> Dict[str, Any]:
    """Per-epoch means of the DPO preference accuracy and reward margin (training pairs), and the held-out
    diagnostics (val pairs against the stage-start policy, one entry per evaluation: step 0 and each epoch end)."""
    acc: Dict[int, List[float]] = {}
    mar: Dict[int, List[float]] = {}
    held: Dict[str, List[float]] = {k: [] for k in HELDOUT_KEYS}
    if os.path.exists(path):
        with open(path) as fh:
            for line in fh:
                r = json.loads(line)
                if r.get("heldout"):
                    for k in HELDOUT_KEYS:
                        held[k].append(float(r.get(k, float("nan"))))
                if "dpo/preference_accuracy" in r:
                    acc.setdefault(r["epoch"], []).append(r["dpo/preference_accuracy"])
                    mar.setdefault(r["epoch"], []).append(r.get("dpo/reward_margin", float("nan")))
    return {
        "preference_accuracy": [float(np.mean(acc[e])) for e in sorted(acc)],
        "reward_margin": [float(np.mean(mar[e])) for e in sorted(mar)],
        "heldout": held,
    }


def evaluate_run(
    agent,
    out: str,
    split: str,
    max_scenes: Optional[int] = None,
    batch: int = 64,
    families: Optional[Dict[str, str]] = None,
) -> Tuple[Dict[str, Any], List[Dict]]:
    """The agent's selected anchor on every scene of ``split`` (features from ``out/features``); its PDM
    sub-scores are that anchor's cache row. ``families``: {token: family} of the split's scenes (default: the
    suite manifest ``out/scenes``). Returns ({'all': metrics, family: metrics}, per-scene rows)."""
    import torch

    tokens, feats, targs = load_features(out, split)
    idx = np.arange(len(tokens))
    if max_scenes is not None and max_scenes < len(tokens):
        idx = np.unique(np.linspace(0, len(tokens) - 1, max_scenes).round().astype(int))  # fixed, spread subset
    fam = families or {e["token"]: e["family"] for e in manifest(os.path.join(out, "scenes"))}
    agent.eval()
    rows = []
    with torch.no_grad():
        for s in range(0, len(idx), batch):
            b = torch.as_tensor(idx[s : s + batch])
            sel = agent({k: v[b] for k, v in feats.items()})["anchor_index"].long()
            for j, i in enumerate(b.tolist()):
                a = int(sel[j])
                rows.append(
                    {
                        "token": tokens[i],
                        "family": fam[tokens[i]],
                        "anchor": a,
                        **{m: float(targs[key][i, a]) for m, key, _ in METRICS},
                    }
                )
    return aggregate(rows), rows


def aggregate(rows: List[Dict]) -> Dict[str, Any]:
    """Per-scene rows -> {'all' | family: {'n', every metric's mean, 'unsafe' share (PDMS < tau)}}."""
    groups: Dict[str, List[Dict]] = {"all": rows}
    for r in rows:
        groups.setdefault(r["family"], []).append(r)
    return {
        g: {
            "n": len(rs),
            **{m: float(np.mean([r[m] for r in rs])) for m, _, _ in METRICS},
            "unsafe": float(np.mean([r["PDMS"] < UNSAFE_TAU for r in rs])),
        }
        for g, rs in sorted(groups.items())
    }


def _fresh_run_dir(rdir: str, fp: str) -> None:
    """Make ``rdir`` the folder of a run of fingerprint ``fp``: a run of another configuration is wiped first (never
    resumed from its state); a run of the same one is kept (it resumes)."""
    stamp = os.path.join(rdir, "fingerprint.txt")
    if os.path.exists(rdir) and (not os.path.exists(stamp) or open(stamp).read().strip() != fp):
        shutil.rmtree(rdir)
    os.makedirs(rdir, exist_ok=True)
    atomic_write_text(stamp, fp + "\n")


def _train_config(cfg: AblationConfig, out: str, rdir: str, variant: str, seed: int, init_policy, ov):
    """The trainer config of a run: the first stage (``distill_epochs``), and the second stage from the seed's
    ``unified`` policy (or ``init_policy``) that control and DPO share; only the loss differs."""
    from ..training.trainer import StageConfig, TrainConfig

    unified = run_dir(out, "unified", seed)
    second = StageConfig(
        epochs=cfg.dpo_epochs,
        lr=cfg.dpo_lr,
        weight_decay=cfg.weight_decay,
        scheduler=cfg.scheduler,
        init_from=os.path.join(out, init_policy) if init_policy else os.path.join(unified, "distill", "policy.pt"),
        freeze_batchnorm=True,
    )
    first = StageConfig(epochs=cfg.distill_epochs, lr=cfg.lr, weight_decay=cfg.weight_decay, scheduler=cfg.scheduler)
    return TrainConfig(
        scenes=os.path.join(out, "scenes"),
        pdms_cache=os.path.join(out, "pdms_cache"),
        out=rdir,
        agent=cfg.agent,
        agent_overrides=ov,
        seed=seed,
        batch_size=cfg.batch_size,
        progress=False,
        distill=second if variant == "control" else first,
        dpo=second,
    )


def _score_splits(cfg: AblationConfig, agent, out: str, rdir: str, extra: Dict[str, Dict[str, str]], res) -> None:
    """Score the agent on train, val, test and the ``extra`` splits into ``res[split]`` and
    ``rdir/scores_<split>.csv`` (one row per scene: token, family, selected anchor, its metrics)."""
    for split in (*SPLITS, *extra):
        max_scenes = cfg.train_eval_scenes if split == "train" else None
        metrics, rows = evaluate_run(agent, out, split, max_scenes, families=extra.get(split))
        res[split] = metrics
        import pandas as pd

        atomic_write_text(os.path.join(rdir, f"scores_{split}.csv"), pd.DataFrame(rows).to_csv(index=False))


def _epochs(out: str, variant: str, seed: int, stage: str, log: str, base_epochs: Optional[int]) -> Dict[str, int]:
    """The run's epochs from the training logs: its own, plus the distillation epochs behind its start."""
    own = _epochs_in_log(log)
    if base_epochs is not None:
        base = base_epochs
    elif variant in FROM_UNIFIED:
        base = _epochs_in_log(os.path.join(run_dir(out, "unified", seed), "distill", "metrics.jsonl"))
    else:
        base = 0
    distill = base + own if stage == "distill" else base
    return {"distill": distill, "dpo": own if stage == "dpo" else 0, "total": own + base}


def run_job(
    out: str,
    cfg_dict: Dict[str, Any],
    variant: str,
    seed: int,
    run_name: Optional[str] = None,
    init_policy: Optional[str] = None,
    base_epochs: Optional[int] = None,
    fingerprint: Optional[str] = None,
    extra_splits: Optional[Dict[str, Dict[str, str]]] = None,
    diagnostics: bool = False,
) -> Dict[str, Any]:
    """Train (or resume) one (variant, seed) run, evaluate it, write its result.json atomically.

    The ``dpo-converged`` protocol (experiments/converged.py) chains second stages: ``run_name`` (folder, default
    ``variant``), ``init_policy`` (the second stage's start, default the seed's ``unified`` policy; path relative
    to ``out``), ``base_epochs`` (distillation epochs behind that start), ``fingerprint`` (default the
    configuration's run fingerprint), ``extra_splits`` ({split: {token: family}}: further feature splits scored
    like test) and ``diagnostics`` (sharpness and Safety DPO pair statistics of the final policy on val,
    training/pair_diagnostics.py)."""
    import torch

    from ..agent.config_loading import agent_from_yaml
    from ..training.trainer import train_stage

    cfg = AblationConfig(**{k: v for k, v in cfg_dict.items() if k != "dpo_samples"})
    fp = fingerprint or cfg.run_fingerprint()
    name = run_name or variant
    rdir = run_dir(out, name, seed)
    if run_complete(out, name, seed, fp):
        return read_json(os.path.join(rdir, RESULT))
    _fresh_run_dir(rdir, fp)
    t0, c0 = time.perf_counter(), time.process_time()
    ov, stage, loss_override = _variant_setup(cfg, variant)
    ov["vocabulary_path"] = os.path.join(out, f"anchors_{cfg.anchors}.npy")
    tc = _train_config(cfg, out, rdir, variant, seed, init_policy, ov)
    # the DPO stage's held-out pairs are built from the val features already computed (not from the scene files)
    heldout = train_dataset(out, "val") if stage == "dpo" else None
    policy = train_stage(
        tc, stage, resume=True, dataset=train_dataset(out), loss_override=loss_override, heldout_dataset=heldout
    )
    t_train = time.perf_counter() - t0
    agent = agent_from_yaml(cfg.agent, loss="score" if variant == "score" else "distill", checkpoint_path=policy, **ov)
    agent.initialize()
    res: Dict[str, Any] = {"variant": variant, "seed": seed, "fingerprint": fp, "policy": os.path.relpath(policy, out)}
    if init_policy:
        res["init_policy"] = init_policy
    _score_splits(cfg, agent, out, rdir, extra_splits or {}, res)
    if diagnostics and variant != "score":
        from ..training.pair_diagnostics import agent_pair_diagnostics

        _, vf, vt = load_features(out, "val")
        res["diagnostics"] = {"val": agent_pair_diagnostics(agent, vf, vt, cfg.dpo_samples, seed)}
    log = os.path.join(rdir, loss_override or stage, "metrics.jsonl")
    dc = agent.distillation_config
    res.update(
        epochs=_epochs(out, variant, seed, stage, log, base_epochs),
        w1=float(dc.w1),
        w2=float(dc.w2),
        N=int(agent.num_anchors),
        K=int(agent.safety_dpo_config.num_samples),
        rejection=agent.safety_dpo_config.rejection if stage == "dpo" else None,
        dpo=_dpo_diagnostics(log) if stage == "dpo" else None,
        seconds={"train": t_train, "evaluate": time.perf_counter() - t0 - t_train, "cpu": time.process_time() - c0},
        threads=torch.get_num_threads(),
    )
    atomic_write_json(os.path.join(rdir, RESULT), res, indent=1)
    return res


def ref_job(out: str, name: str, fp: str) -> Dict[str, Any]:
    """The privileged reference ``name`` (pdm_closed, human) on the test split with ``evaluate_agent``, written
    to ``out/references/<name>/result.json`` (skipped when done with the data fingerprint ``fp``)."""
    from ..evaluation.common import load_agent
    from ..evaluation.evaluate import evaluate_agent
    from ..training.trainer import select_scene_files

    rdir = os.path.join(out, "references", name)
    r = read_json(os.path.join(rdir, RESULT))
    if r and r.get("fingerprint") == fp and "unsafe" in r["test"]["all"]:
        return r
    t0 = time.perf_counter()
    df = evaluate_agent(load_agent(name), select_scene_files(os.path.join(out, "scenes"), "test"), rdir, verbose=False)
    df = df[df["token"] != "average"]
    rows = [
        {"token": t, "family": f, **{m: float(row[col]) for m, _, col in METRICS}}
        for t, f, (_, row) in zip(df["token"], df["family"], df.iterrows())
    ]
    res = {
        "variant": name,
        "fingerprint": fp,
        "test": aggregate(rows),
        "seconds": {"evaluate": time.perf_counter() - t0},
    }
    atomic_write_json(os.path.join(rdir, RESULT), res, indent=1)
    return res
