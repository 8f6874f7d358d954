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

import json
import os
import shutil
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..common.atomic import atomic_write_json, atomic_write_text, atomic_write_with
from ..scoring.metric_sets import SCORE_COLUMN, SCORE_TARGET, TAU
from ..scoring.metric_sets import V1_1 as _MS
from .ablation_config import FROM_UNIFIED, VARIANT_NAMES, VARIANTS, AblationConfig

__all__ = ["run_ablation", "evaluate_run", "summarize", "METRICS", "VARIANT_NAMES"]

#: (short name, score-target key, NAVSIM csv column) of the PDMS inputs and the PDMS (scoring.metric_sets)
METRICS = tuple((_MS.short_name(m), f"score_{m}", _MS.navsim_names[m]) for m in _MS.reported) + (
    (_MS.short_name(SCORE_COLUMN), SCORE_TARGET, SCORE_COLUMN),
)
SPLITS = ("train", "val", "test")
#: a selected anchor with PDMS below this is an "unsafe choice" (Safety DPO's tau): the ``unsafe`` column
UNSAFE_TAU = TAU
REFERENCES = (("pdm_closed", "PDM-Closed (privileged)"), ("human", "human (privileged)"))
RESULT = "result.json"
#: the trainer's held-out DPO diagnostics (training/trainer.py HeldoutPairs), as logged in metrics.jsonl
HELDOUT_KEYS = ("heldout_pref_acc", "heldout_margin", "heldout_dlogp_chosen", "heldout_dlogp_rejected")


def _log(msg: str) -> None:
    print(f"[ablate] {msg}", flush=True)


# ============================================================================================ workers
def _init_worker(owner_pid: Optional[int] = None) -> None:
    from ..common.processes import die_with_parent

    # a killed ablate (its process alone, even kill -9) leaves no run training on behind it: an orphaned worker
    # would keep writing into the run folders that the next ablate resumes
    die_with_parent(owner_pid)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[v] = "1"
    import torch

    torch.set_num_threads(1)


def _executor(workers: int):
    import multiprocessing as mp

    return ProcessPoolExecutor(
        max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(os.getpid(),)
    )


_EX = None  # the run's one process pool (spawned once: every worker imports torch once)


def _map(fn, args: Sequence[tuple], workers: int) -> list:
    if _EX is None or len(args) <= 1:
        return [fn(*a) for a in args]
    return list(_EX.map(fn, *zip(*args)))


def _chunks(items: Sequence, k: int) -> List[list]:
    k = max(1, min(k, len(items)))
    return [list(items[i::k]) for i in range(k)]


# ============================================================================================== data
def _families():
    from ..synthetic.families import FAMILIES

    return list(FAMILIES)


def _gen_chunk(scenes: str, seed: int, indices: List[int]) -> int:
    from ..scenes.io import SCENE_SUFFIX, save_scene
    from ..synthetic.generator import generate_scene, scene_token, split_of

    fams, made = _families(), 0
    for i in indices:
        fam = fams[i % len(fams)]
        path = os.path.join(scenes, split_of(seed, i // len(fams)), scene_token(seed, i, fam) + SCENE_SUFFIX)
        if not os.path.exists(path):
            os.makedirs(os.path.dirname(path), exist_ok=True)
            save_scene(path, generate_scene(fam, seed, i))
            made += 1
    return made


def _suite(cfg: AblationConfig, scenes: str) -> bool:
    from ..scenes.io import MANIFEST_NAME
    from ..synthetic.generator import generate_suite

    mpath = os.path.join(scenes, MANIFEST_NAME)
    if os.path.exists(mpath):
        with open(mpath) as fh:
            m = json.load(fh)
        if m.get("n") == cfg.suite_scenes and m.get("seed") == cfg.suite_seed:
            return False
    made = sum(
        _map(
            _gen_chunk,
            [(scenes, cfg.suite_seed, c) for c in _chunks(range(cfg.suite_scenes), cfg.workers * 4)],
            cfg.workers,
        )
    )
    generate_suite(scenes, cfg.suite_scenes, cfg.suite_seed, progress=False)  # every file exists: writes the manifest
    _log(f"suite: {made} scenes generated ({cfg.suite_scenes} in the suite)")
    return True


def _manifest(scenes: str) -> List[Dict[str, Any]]:
    from ..scenes.io import MANIFEST_NAME

    with open(os.path.join(scenes, MANIFEST_NAME)) as fh:
        return json.load(fh)["scenes"]


def _pool_chunk(seed: int, indices: List[int]) -> Tuple[np.ndarray, List[str]]:
    from ..synthetic.generator import scene_token
    from ..synthetic.pool import pool_trajectory

    fams = _families()
    trajs = [pool_trajectory(fams[i % len(fams)], seed, i) for i in indices]
    return np.asarray(trajs).reshape(-1, 40, 3), [scene_token(seed, i, fams[i % len(fams)]) for i in indices]


def _vocabulary(cfg: AblationConfig, out: str, scenes: str) -> Tuple[str, bool]:
    from ..anchors.build import build_vocabulary, write_vocabulary

    vocab = os.path.join(out, f"anchors_{cfg.anchors}.npy")
    tok_path = os.path.join(out, "pool_tokens.json")
    if os.path.exists(vocab) and os.path.exists(tok_path):
        return vocab, False
    parts = _map(
        _pool_chunk, [(cfg.pool_seed, c) for c in _chunks(range(cfg.pool_trajectories), cfg.workers)], cfg.workers
    )
    order = np.argsort(np.concatenate([np.asarray(c) for c in _chunks(range(cfg.pool_trajectories), cfg.workers)]))
    trajs = np.concatenate([p[0] for p in parts])[order]
    tokens = [t for p in parts for t in p[1]]
    tokens = [tokens[i] for i in order]
    evaluated = {e["token"] for e in _manifest(scenes)}
    common = evaluated & set(tokens)
    if common:
        raise ValueError(
            f"AblationConfig.pool_seed: the pool shares {len(common)} tokens with the evaluated suite (e.g. "
            f"{sorted(common)[0]})"
        )
    build = build_vocabulary(trajs, cfg.anchors, seed=cfg.kmeans_seed)
    atomic_write_json(tok_path, {"pool_seed": cfg.pool_seed, "n": len(tokens), "tokens": tokens})
    write_vocabulary(
        vocab,
        build,
        {
            "command": f"drivedpo ablate --preset {cfg.name}",
            "seed": cfg.kmeans_seed,
            "data": {
                "source": "synthetic.pool.human_pool",
                "pool_seed": cfg.pool_seed,
                "trajectories": len(tokens),
                "disjoint_from_suite_seed": cfg.suite_seed,
            },
        },
    )
    _log(f"vocabulary: k-means {cfg.anchors} of {len(tokens)} pool humans (seed {cfg.pool_seed}) -> {vocab}")
    return vocab, True


def _cache(cfg: AblationConfig, out: str, scenes: str, vocab: str) -> Tuple[str, bool]:
    from ..caches import build_cache
    from ..caches.format import check_cache_vocabulary

    cache = os.path.join(out, "pdms_cache")
    done = os.path.join(cache, ".ablation_complete")
    if os.path.exists(done):  # a finished cache is reused only for the same vocabulary file
        check_cache_vocabulary(
            cache, vocab, vocab, "ablate: the existing pdms_cache was built for another anchor vocabulary"
        )
        return cache, False
    workers = cfg.workers if cfg.suite_scenes >= 100 else 1  # a small suite is not worth spawning scorer processes
    rep = build_cache(cache, vocab, scenes_dir=scenes, workers=workers, progress=False)
    if rep.failed:
        raise RuntimeError(f"cache build failed on {len(rep.failed)} scenes: {rep.failed[:3]}")
    atomic_write_text(done, "ok\n")
    return cache, True


def _agent_kwargs(cfg: AblationConfig, vocab: str, cache: Optional[str]) -> Dict[str, Any]:
    return {**cfg.agent_overrides, "vocabulary_path": vocab, "pdms_cache_path": cache}


def _feature_chunk(agent_yaml: str, kwargs: Dict[str, Any], files: List[str], path: str) -> None:
    import torch

    from ..agent.config_loading import agent_from_yaml
    from ..scenes.io import load_scene

    agent = agent_from_yaml(agent_yaml, **kwargs)
    feats, targs, tokens = [], [], []
    for f in files:
        rec = load_scene(f)
        ai = rec.scene.get_agent_input()
        fd: Dict[str, Any] = {}
        for b in agent.get_feature_builders():
            fd.update(b.compute_features(ai))
        td: Dict[str, Any] = {}
        for b in agent.get_target_builders():
            td.update(b.compute_targets(rec.scene))
        feats.append(fd)
        targs.append(td)
        tokens.append(rec.token)
    blob = {
        "tokens": tokens,
        "feats": {k: torch.stack([d[k] for d in feats]) for k in feats[0]},
        "targs": {k: torch.stack([d[k] for d in targs]) for k in targs[0]},
    }
    atomic_write_with(path, lambda fh: torch.save(blob, fh))


def _features(cfg: AblationConfig, out: str, scenes: str, vocab: str, cache: str) -> bool:
    from ..training.trainer import select_scene_files

    did = False
    for split in SPLITS:
        d = os.path.join(out, "features", split)
        done = os.path.join(d, "done.json")
        if os.path.exists(done):
            continue
        files = select_scene_files(scenes, split)
        chunks = _chunks(files, cfg.workers * 2)
        os.makedirs(d, exist_ok=True)
        paths = [os.path.join(d, f"chunk{k:03d}.pt") for k in range(len(chunks))]
        todo = [
            (cfg.agent, _agent_kwargs(cfg, vocab, cache), c, p) for c, p in zip(chunks, paths) if not os.path.exists(p)
        ]
        _map(_feature_chunk, todo, cfg.workers)
        atomic_write_json(done, {"chunks": [os.path.basename(p) for p in paths], "scenes": len(files)})
        did = True
    return did


_DATASETS: Dict[str, Any] = {}


def load_features(out: str, split: str):
    """``(tokens, feats {key: (M, ...)}, targs {key: (M, ...)})`` of a split (cached per process)."""
    import torch

    key = os.path.join(os.path.abspath(out), split)
    if key not in _DATASETS:
        d = os.path.join(out, "features", split)
        with open(os.path.join(d, "done.json")) as fh:
            chunks = json.load(fh)["chunks"]
        blobs = [torch.load(os.path.join(d, c), map_location="cpu", weights_only=True) for c in chunks]
        tokens = [t for b in blobs for t in b["tokens"]]
        order = np.argsort(tokens, kind="stable")
        idx = torch.as_tensor(order)
        feats = {k: torch.cat([b["feats"][k] for b in blobs])[idx] for k in blobs[0]["feats"]}
        targs = {k: torch.cat([b["targs"][k] for b in blobs])[idx] for k in blobs[0]["targs"]}
        _DATASETS[key] = ([tokens[i] for i in order], feats, targs)
    return _DATASETS[key]


def _train_dataset(out: str, split: str = "train"):
    """A split (default train) as the trainer's ``SceneDataset`` (items are views of the stacked tensors)."""
    from ..training.trainer import SceneDataset

    tokens, feats, targs = load_features(out, split)
    ds = SceneDataset.__new__(SceneDataset)
    ds.files, ds.tokens = [], list(tokens)
    ds.items = [({k: v[i] for k, v in feats.items()}, {k: v[i] for k, v in targs.items()}) for i in range(len(tokens))]
    return ds


def anchor_distances(vocab: np.ndarray, human: np.ndarray) -> np.ndarray:
    """Per scene: min over anchors of the mean over the 8 NAVSIM poses (0.5 .. 4 s) of the xy distance [m]
    between anchor and human. ``vocab`` (N, 40 | 8, 3), ``human`` (M, 8, 3)."""
    v = np.asarray(vocab, np.float64)
    v = v[:, 4::5, :2] if v.shape[1] == 40 else v[:, :, :2]
    h = np.asarray(human, np.float64)[:, :, :2]
    out = np.empty(len(h))
    for i in range(0, len(h), 256):
        d = np.linalg.norm(h[i : i + 256, None] - v[None], axis=-1).mean(-1)  # (b, N)
        out[i : i + 256] = d.min(1)
    return out


# ============================================================================================== runs
def _run_dir(out: str, variant: str, seed: int) -> str:
    return os.path.join(out, "runs", f"seed{seed}", variant)


def _read_json(path: str) -> Optional[Dict[str, Any]]:
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, json.JSONDecodeError):
        return None


def run_complete(out: str, variant: str, seed: int, fingerprint: str) -> bool:
    r = _read_json(os.path.join(_run_dir(out, variant, seed), RESULT))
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
    fam = families or {e["token"]: e["family"] for e in _manifest(os.path.join(out, "scenes"))}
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
    return _aggregate(rows), rows


def _aggregate(rows: List[Dict]) -> Dict[str, Any]:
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


def _run_job(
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
    from ..training.trainer import StageConfig, TrainConfig, train_stage

    cfg = AblationConfig(**{k: v for k, v in cfg_dict.items() if k != "dpo_samples"})
    fp = fingerprint or cfg.run_fingerprint()
    name = run_name or variant
    rdir = _run_dir(out, name, seed)
    if run_complete(out, name, seed, fp):
        return _read_json(os.path.join(rdir, RESULT))
    stamp = os.path.join(rdir, "fingerprint.txt")
    if os.path.exists(rdir) and (not os.path.exists(stamp) or open(stamp).read().strip() != fp):
        shutil.rmtree(rdir)  # a run of another configuration: never resume from its state
    os.makedirs(rdir, exist_ok=True)
    atomic_write_text(stamp, fp + "\n")
    t0, c0 = time.perf_counter(), time.process_time()
    vocab = os.path.join(out, f"anchors_{cfg.anchors}.npy")
    cache = os.path.join(out, "pdms_cache")
    ov, stage, loss_override = _variant_setup(cfg, variant)
    ov["vocabulary_path"] = vocab
    unified = _run_dir(out, "unified", seed)
    second = StageConfig(  # control and DPO: the same second stage from the unified policy; only the loss differs
        epochs=cfg.dpo_epochs,
        lr=cfg.dpo_lr,
        weight_decay=cfg.weight_decay,
        scheduler=cfg.scheduler,
        init_from=os.path.join(out, init_policy) if init_policy else os.path.join(unified, "distill", "policy.pt"),
        freeze_batchnorm=True,
    )
    first = StageConfig(epochs=cfg.distill_epochs, lr=cfg.lr, weight_decay=cfg.weight_decay, scheduler=cfg.scheduler)
    tc = TrainConfig(
        scenes=os.path.join(out, "scenes"),
        pdms_cache=cache,
        out=rdir,
        agent=cfg.agent,
        agent_overrides=ov,
        seed=seed,
        batch_size=cfg.batch_size,
        progress=False,
        distill=second if variant == "control" else first,
        dpo=second,
    )
    # the DPO stage's held-out pairs are built from the val features already computed (not from the scene files)
    heldout = _train_dataset(out, "val") if stage == "dpo" else None
    policy = train_stage(
        tc, stage, resume=True, dataset=_train_dataset(out), loss_override=loss_override, heldout_dataset=heldout
    )
    t_train = time.perf_counter() - t0
    agent = agent_from_yaml(cfg.agent, loss="score" if variant == "score" else "distill", checkpoint_path=policy, **ov)
    agent.initialize()
    res: Dict[str, Any] = {"variant": variant, "seed": seed, "fingerprint": fp, "policy": os.path.relpath(policy, out)}
    if init_policy:
        res["init_policy"] = init_policy
    extra = extra_splits or {}
    for split in (*SPLITS, *extra):
        max_scenes = cfg.train_eval_scenes if split == "train" else None
        metrics, rows = evaluate_run(agent, out, split, max_scenes, families=extra.get(split))
        res[split] = metrics
        import pandas as pd

        atomic_write_text(os.path.join(rdir, f"scores_{split}.csv"), pd.DataFrame(rows).to_csv(index=False))
    if diagnostics and variant != "score":
        from ..training.pair_diagnostics import agent_pair_diagnostics

        _, vf, vt = load_features(out, "val")
        res["diagnostics"] = {"val": agent_pair_diagnostics(agent, vf, vt, cfg.dpo_samples, seed)}
    log = os.path.join(rdir, loss_override or stage, "metrics.jsonl")
    own = _epochs_in_log(log)
    second_stage = variant in FROM_UNIFIED
    if base_epochs is not None:
        base = base_epochs
    else:
        base = _epochs_in_log(os.path.join(unified, "distill", "metrics.jsonl")) if second_stage else 0
    dc = agent.distillation_config
    res.update(
        epochs={
            "distill": base + own if stage == "distill" else base,
            "dpo": own if stage == "dpo" else 0,
            "total": own + base,
        },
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


def _ref_job(out: str, name: str, fp: str) -> Dict[str, Any]:
    from ..evaluation.common import load_agent
    from ..evaluation.evaluate import evaluate_agent
    from ..training.trainer import select_scene_files

    rdir = os.path.join(out, "references", name)
    r = _read_json(os.path.join(rdir, RESULT))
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
        "test": _aggregate(rows),
        "seconds": {"evaluate": time.perf_counter() - t0},
    }
    atomic_write_json(os.path.join(rdir, RESULT), res, indent=1)
    return res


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
            results[job] = _read_json(os.path.join(_run_dir(out, v, s), RESULT))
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
        f = ex.submit(_ref_job, out, s, fp_data) if v == "ref" else ex.submit(_run_job, out, cd, v, s)
        return f, job, t

    def unlocked():
        nonlocal waiting
        now = [j for j in waiting if ("unified", j[1]) in results]
        waiting = [j for j in waiting if j not in now]
        return now

    ready = unlocked() + ready  # dependents whose unified run is already complete go first
    if _EX is None:
        while ready:
            job = ready.pop(0)
            v, s = job
            r = _ref_job(out, s, fp_data) if v == "ref" else _run_job(out, cd, v, s)
            _store(job, r, results, refs)
            ready = unlocked() + ready
    else:
        ex = _EX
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


# ============================================================================================ driver
def run_ablation(cfg: AblationConfig, out: str) -> "object":
    """Run (or resume) the whole protocol into ``out``; returns the per-run table (pandas DataFrame)."""
    global _EX
    if cfg.workers <= 1:
        return _run_ablation(cfg, out)
    _EX = _executor(cfg.workers)
    try:
        return _run_ablation(cfg, out)
    finally:
        _EX.shutdown(wait=True, cancel_futures=True)
        _EX = None


def _run_ablation(cfg: AblationConfig, out: str) -> "object":
    t_all = time.perf_counter()
    timings = _read_json(os.path.join(out, "timings.json")) or {}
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


def prepare_data(cfg: AblationConfig, out: str, timings: Dict[str, float]) -> str:
    """Steps 1-4 (suite, vocabulary, cache, features) into ``out``, each skipped when done; the seconds of the
    steps run now go to ``timings`` (and ``out/timings.json``). Returns the vocabulary path."""
    os.makedirs(out, exist_ok=True)
    meta_path = os.path.join(out, "data.json")
    meta = _read_json(meta_path)
    if meta and meta.get("data_fingerprint") != cfg.data_fingerprint():
        raise ValueError(
            f"{out}: holds the data of another configuration ({meta.get('config', {}).get('name')}: suite / pool / "
            f"anchors differ); use a new --out"
        )
    atomic_write_json(meta_path, {"data_fingerprint": cfg.data_fingerprint(), "config": cfg.to_dict()}, indent=1)
    scenes = os.path.join(out, "scenes")

    def timed(name, fn, *a):
        t = time.perf_counter()
        r = fn(*a)
        did = r[1] if isinstance(r, tuple) else r
        if did:
            timings[name] = time.perf_counter() - t
            atomic_write_json(os.path.join(out, "timings.json"), timings, indent=1)
        return r

    _log(f"1/6 suite ({cfg.suite_scenes} scenes, seed {cfg.suite_seed})")
    timed("suite", _suite, cfg, scenes)
    _log(f"2/6 vocabulary (N = {cfg.anchors}) from {cfg.pool_trajectories} pool humans of seed {cfg.pool_seed}")
    vocab, _ = timed("vocabulary", _vocabulary, cfg, out, scenes)
    _log("3/6 per-anchor PDMS cache")
    cache, _ = timed("cache", _cache, cfg, out, scenes, vocab)
    _log(f"4/6 features ({', '.join(SPLITS)})")
    timed("features", _features, cfg, out, scenes, vocab, cache)
    return vocab


def _vocab_stats(out: str, vocab_path: str) -> Dict[str, Dict[str, float]]:
    from ..anchors.vocabulary import load_vocabulary

    v = load_vocabulary(vocab_path)
    stats = {}
    for split in SPLITS:
        _, _, targs = load_features(out, split)
        d = anchor_distances(v, targs["trajectory"].numpy())
        stats[split] = {"mean": float(d.mean()), "median": float(np.median(d)), "n": int(len(d))}
    return stats


def write_tables(cfg: AblationConfig, out: str, results: Dict, refs: Dict, vocab: str, timings: Dict[str, float]):
    import pandas as pd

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
    for name, r in refs.items():
        for fam, m in r["test"].items():
            rows.append({"variant": name, "seed": -1, "split": "test", "family": fam, **m})
    df = pd.DataFrame(rows)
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


def _ms(vals) -> str:
    vals = np.asarray(list(vals), dtype=float)
    if len(vals) == 0:
        return "—"
    if len(vals) == 1:
        return f"{vals[0]:.3f}"
    return f"{vals.mean():.3f} ± {vals.std(ddof=1):.3f}"


def summarize(cfg: AblationConfig, df, results: Dict, vstats: Dict, timings: Dict[str, float]) -> str:
    """``ablation.md``: configuration, main table, per-family tables, vocabulary distances, DPO diagnostics, costs."""
    labels = {v: f"{v} ({p}: {s})" for v, p, s in VARIANTS}
    labels.update(dict(REFERENCES))
    L = [f"# Ablation, preset `{cfg.name}`", ""]
    n_tr, n_va, n_te = vstats["train"]["n"], vstats["val"]["n"], vstats["test"]["n"]
    L += ["## Configuration", "", "| field | value |", "|---|---|"]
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
    L += [f"| {k} | {v} |" for k, v in conf] + [""]
    L += [
        "## Vocabulary coverage",
        "",
        "Nearest-anchor distance to the human: min over anchors of the mean xy distance over the 8 poses (0.5 .. 4 s) "
        "[m].",
        "",
        "| split | mean | median | scenes |",
        "|---|---|---|---|",
    ]
    L += [f"| {s} | {vstats[s]['mean']:.3f} | {vstats[s]['median']:.3f} | {vstats[s]['n']} |" for s in SPLITS] + [""]
    cols = [m for m, _, _ in METRICS]
    order = [v for v in cfg.variants] + [n for n, _ in REFERENCES]
    allrows = df[df["family"] == "all"]
    L += [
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
    secs = [r["seconds"]["train"] for r in results.values() if r]
    if secs:
        cpu = [r["seconds"].get("cpu", float("nan")) for r in results.values() if r]
        L += [
            "",
            f"Per-run training time: mean {np.mean(secs):.0f} s, max {np.max(secs):.0f} s wall; CPU (train + evaluate) "
            f"mean {np.nanmean(cpu):.0f} s, total {np.nansum(cpu):.0f} s (1 torch thread each).",
        ]
    return "\n".join(L) + "\n"
