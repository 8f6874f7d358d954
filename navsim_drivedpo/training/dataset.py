"""The trainer's data: scene files of a split, the preloaded :class:`SceneDataset` of features and targets (the
agent's own builders), seeded batch order, and the agent a :class:`~navsim_drivedpo.training.config.TrainConfig`
names."""

from __future__ import annotations

import json
import os
from typing import Dict, List, Optional

import numpy as np
import torch

from .config import TrainConfig


def select_scene_files(scenes_dir: str, split: Optional[str], max_scenes: Optional[int] = None) -> List[str]:
    """Scene files of ``split`` (from the suite manifest when present; all files otherwise), sorted."""
    from ..scenes.io import MANIFEST_NAME, list_scene_files

    mpath = os.path.join(scenes_dir, MANIFEST_NAME)
    if split and os.path.exists(mpath):
        with open(mpath) as fh:
            entries = json.load(fh)["scenes"]
        files = sorted(os.path.join(scenes_dir, e["file"]) for e in entries if e["split"] == split)
    else:
        files = list_scene_files(scenes_dir)
    if max_scenes:
        files = files[:max_scenes]
    if not files:
        raise ValueError(f"{scenes_dir}: no scene files{' of split ' + repr(split) if split else ''}")
    return files


#: feature keys holding images in [0, 1]: stored as uint8 in memory, converted to float32 / 255 at batching
IMAGE_FEATURE_KEYS = ("camera_feature",)


def _compact(key: str, value: torch.Tensor) -> torch.Tensor:
    if key in IMAGE_FEATURE_KEYS and value.is_floating_point():
        return value.mul(255.0).round_().clamp_(0, 255).to(torch.uint8)
    return value


def _expand(value: torch.Tensor) -> torch.Tensor:
    return value.float().div_(255.0) if value.dtype == torch.uint8 else value


class SceneDataset(torch.utils.data.Dataset):
    """(features, targets) of every scene, computed by the agent's own builders (NAVSIM's Dataset contract),
    preloaded once (synthetic suites are small): scenes are decoded and featurised here only, never again per
    epoch.  With ``compact_images`` (default) the image features (``camera_feature``, float in [0, 1]) are kept
    as uint8 (x 255, rounded: within 0.5 / 255 of the builder's output, NAVSIM's own cv2 resize is uint8 too)
    and become float32 only in the batch; 3 x 64 x 256 takes 48 KiB per scene instead of 192 KiB."""

    def __init__(
        self, files: List[str], feature_builders, target_builders, progress: bool = False, compact_images: bool = True
    ):
        from tqdm import tqdm

        from ..scenes.io import load_scene

        self.files = files
        self.items = []
        self.tokens = []
        for path in tqdm(files, desc="features", unit="scene", disable=not progress):
            rec = load_scene(path)
            if rec.scene is None:
                raise ValueError(
                    f"{path}: has no sensor scene (imported metric-only scenes cannot be used for training)"
                )
            ai = rec.scene.get_agent_input()
            feats: Dict[str, torch.Tensor] = {}
            for b in feature_builders:
                feats.update(b.compute_features(ai))
            if compact_images:
                feats = {k: _compact(k, v) for k, v in feats.items()}
            targs: Dict[str, torch.Tensor] = {}
            for b in target_builders:
                targs.update(b.compute_targets(rec.scene))
            self.items.append((feats, targs))
            self.tokens.append(rec.token)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i):
        feats, targs = self.items[i]
        return {k: _expand(v) for k, v in feats.items()}, targs


def epoch_batches(n: int, batch_size: int, seed: int, epoch: int) -> List[np.ndarray]:
    order = np.random.default_rng([seed, epoch, 17]).permutation(n)
    return [order[i : i + batch_size] for i in range(0, n, batch_size)]


def collate(ds: SceneDataset, idx: np.ndarray):
    feats = {k: _expand(torch.stack([ds.items[i][0][k] for i in idx])) for k in ds.items[idx[0]][0]}
    targs = {k: torch.stack([ds.items[i][1][k] for i in idx]) for k in ds.items[idx[0]][1]}
    return feats, targs


def build_heldout_dataset(cfg: TrainConfig, agent=None) -> Optional[SceneDataset]:
    """Features / targets of ``cfg.heldout_split`` (None when it is off, has no scenes, or ``train_split`` is
    None: then every scene is a training scene)."""
    if not cfg.heldout_split or cfg.train_split is None:
        return None
    try:
        files = select_scene_files(cfg.scenes, cfg.heldout_split, cfg.heldout_max_scenes)
    except ValueError:
        return None
    from ..scenes.io import MANIFEST_NAME

    if not os.path.exists(os.path.join(cfg.scenes, MANIFEST_NAME)):
        return None  # no splits: every file would be a training file
    agent = agent if agent is not None else build_agent(cfg, "distill", None)
    return SceneDataset(files, agent.get_feature_builders(), agent.get_target_builders(), progress=False)


def build_agent(cfg: TrainConfig, stage: str, init_from: Optional[str]):
    from ..agent.config_loading import agent_from_yaml

    overrides = dict(cfg.agent_overrides)
    overrides.update({"loss": stage, "pdms_cache_path": cfg.pdms_cache, "checkpoint_path": None})
    if init_from:
        overrides["init_checkpoint_path"] = init_from
    overrides.setdefault("dpo_seed", cfg.seed)
    return agent_from_yaml(cfg.agent, **overrides)


def check_cache_scenes(cfg: TrainConfig, files: List[str]) -> None:
    """The PDMS cache was scored on these very scene files (``caches.open_verified``: a scene changed under the
    same token since it was scored is refused, naming the remedy: rerun ``cache build``)."""
    if os.path.isfile(os.path.join(cfg.pdms_cache, "header.json")):
        from ..caches.loader import open_verified

        open_verified(cfg.pdms_cache, scene_files=files)


def build_dataset(cfg: TrainConfig, split: Optional[str] = None) -> SceneDataset:
    """Features and targets of the training split, with the builders of the configured agent."""
    agent = build_agent(cfg, "distill", None)
    files = select_scene_files(cfg.scenes, split if split is not None else cfg.train_split, cfg.max_scenes)
    check_cache_scenes(cfg, files)
    return SceneDataset(files, agent.get_feature_builders(), agent.get_target_builders(), progress=cfg.progress)
