"""Steps 1-4 of the ablation protocols (experiments/ablation.py, experiments/converged.py): the data every run
reads, each step skipped when done (docs/ablation.md).

1. **suite**: ``suite_scenes`` synthetic scenes of ``suite_seed`` (70 / 15 / 15 train / val / test per family),
   generated in ``workers`` processes;
2. **vocabulary**: k-means (N = ``anchors``) of a pool of human drives of the *other* seed ``pool_seed``
   (:func:`navsim_drivedpo.synthetic.pool.human_pool`: world builder only), so no evaluated scene is in the
   pool (checked: ``pool_tokens.json`` ∩ suite tokens = ∅);
3. **cache**: per-anchor PDMS of every scene (our scorer);
4. **features**: the agent's feature / target builders over the train, val and test splits, once, in
   ``features/<split>/chunk<k>.pt`` (:func:`load_features` reads them back in token order).
"""

from __future__ import annotations

import json
import os
import time
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..common.atomic import atomic_write_json, atomic_write_text, atomic_write_with
from .ablation_config import AblationConfig
from .ablation_pool import chunks, pmap

__all__ = [
    "SPLITS",
    "prepare_data",
    "load_features",
    "train_dataset",
    "anchor_distances",
    "family_names",
    "manifest",
    "gen_chunk",
    "feature_chunk",
    "feature_chunks",
    "agent_kwargs",
    "read_json",
]

SPLITS = ("train", "val", "test")


def _log(msg: str) -> None:
    print(f"[ablate] {msg}", flush=True)


def read_json(path: str) -> Optional[Dict[str, Any]]:
    """The JSON file at ``path``, or None when it is missing or not (yet) valid JSON."""
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, json.JSONDecodeError):
        return None


def family_names() -> List[str]:
    """The synthetic families, in the order the suite deals scene indices to them (index i -> i % 6)."""
    from ..synthetic.families import FAMILIES

    return list(FAMILIES)


def gen_chunk(scenes: str, seed: int, indices: List[int]) -> int:
    """Scenes ``indices`` of the suite of ``seed`` into ``scenes/<split>/`` (a file already there is kept);
    returns how many were generated."""
    from ..scenes.io import SCENE_SUFFIX, save_scene
    from ..synthetic.generator import generate_scene, scene_token, split_of

    fams, made = family_names(), 0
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
        pmap(
            gen_chunk,
            [(scenes, cfg.suite_seed, c) for c in chunks(range(cfg.suite_scenes), cfg.workers * 4)],
            cfg.workers,
        )
    )
    generate_suite(scenes, cfg.suite_scenes, cfg.suite_seed, progress=False)  # every file exists: writes the manifest
    _log(f"suite: {made} scenes generated ({cfg.suite_scenes} in the suite)")
    return True


def manifest(scenes: str) -> List[Dict[str, Any]]:
    """The scene entries (token, family, split, file) of the suite manifest in ``scenes``."""
    from ..scenes.io import MANIFEST_NAME

    with open(os.path.join(scenes, MANIFEST_NAME)) as fh:
        return json.load(fh)["scenes"]


def _pool_chunk(seed: int, indices: List[int]) -> Tuple[np.ndarray, List[str]]:
    from ..synthetic.generator import scene_token
    from ..synthetic.pool import pool_trajectory

    fams = family_names()
    trajs = [pool_trajectory(fams[i % len(fams)], seed, i) for i in indices]
    return np.asarray(trajs).reshape(-1, 40, 3), [scene_token(seed, i, fams[i % len(fams)]) for i in indices]


def _vocabulary(cfg: AblationConfig, out: str, scenes: str) -> Tuple[str, bool]:
    from ..anchors.build import build_vocabulary, write_vocabulary

    vocab = os.path.join(out, f"anchors_{cfg.anchors}.npy")
    tok_path = os.path.join(out, "pool_tokens.json")
    if os.path.exists(vocab) and os.path.exists(tok_path):
        return vocab, False
    parts = pmap(
        _pool_chunk, [(cfg.pool_seed, c) for c in chunks(range(cfg.pool_trajectories), cfg.workers)], cfg.workers
    )
    order = np.argsort(np.concatenate([np.asarray(c) for c in chunks(range(cfg.pool_trajectories), cfg.workers)]))
    trajs = np.concatenate([p[0] for p in parts])[order]
    tokens = [t for p in parts for t in p[1]]
    tokens = [tokens[i] for i in order]
    evaluated = {e["token"] for e in manifest(scenes)}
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


def agent_kwargs(cfg: AblationConfig, vocab: str, cache: Optional[str]) -> Dict[str, Any]:
    """The agent YAML's overrides of a protocol run: the config's, with its vocabulary and PDMS cache."""
    return {**cfg.agent_overrides, "vocabulary_path": vocab, "pdms_cache_path": cache}


def feature_chunk(agent_yaml: str, kwargs: Dict[str, Any], files: List[str], path: str) -> None:
    """The agent's features and targets of the scene ``files``, stacked per key, with their tokens, into the
    torch file ``path`` (atomic)."""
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


def feature_chunks(cfg: AblationConfig, d: str, files: List[str], vocab: str, cache: Optional[str]) -> List[str]:
    """The features and targets of ``files`` into ``d/chunk<k>.pt`` (``2 * workers`` chunks; a chunk already
    written is kept); returns the chunk paths in order. The caller marks the folder done (``done.json``)."""
    parts = chunks(files, cfg.workers * 2)
    os.makedirs(d, exist_ok=True)
    paths = [os.path.join(d, f"chunk{k:03d}.pt") for k in range(len(parts))]
    kw = agent_kwargs(cfg, vocab, cache)
    pmap(feature_chunk, [(cfg.agent, kw, c, p) for c, p in zip(parts, paths) if not os.path.exists(p)], cfg.workers)
    return paths


def _features(cfg: AblationConfig, out: str, scenes: str, vocab: str, cache: str) -> bool:
    from ..training.trainer import select_scene_files

    did = False
    for split in SPLITS:
        d = os.path.join(out, "features", split)
        done = os.path.join(d, "done.json")
        if os.path.exists(done):
            continue
        files = select_scene_files(scenes, split)
        paths = feature_chunks(cfg, d, files, vocab, cache)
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
            names = json.load(fh)["chunks"]
        blobs = [torch.load(os.path.join(d, c), map_location="cpu", weights_only=True) for c in names]
        tokens = [t for b in blobs for t in b["tokens"]]
        order = np.argsort(tokens, kind="stable")
        idx = torch.as_tensor(order)
        feats = {k: torch.cat([b["feats"][k] for b in blobs])[idx] for k in blobs[0]["feats"]}
        targs = {k: torch.cat([b["targs"][k] for b in blobs])[idx] for k in blobs[0]["targs"]}
        _DATASETS[key] = ([tokens[i] for i in order], feats, targs)
    return _DATASETS[key]


def train_dataset(out: str, split: str = "train"):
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


def prepare_data(cfg: AblationConfig, out: str, timings: Dict[str, float]) -> str:
    """Steps 1-4 (suite, vocabulary, cache, features) into ``out``, each skipped when done; the seconds of the
    steps run now go to ``timings`` (and ``out/timings.json``). Returns the vocabulary path."""
    os.makedirs(out, exist_ok=True)
    meta_path = os.path.join(out, "data.json")
    meta = read_json(meta_path)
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
