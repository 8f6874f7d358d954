"""The trainer's config (``drivedpo train --config FILE``): :class:`TrainConfig` with a :class:`StageConfig` per
stage (distillation, Safety DPO), read with the bounded reader and validated field by field (types, ranges,
:data:`TRAIN_BOUNDS`, an ``out`` apart from its inputs) before any work."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

from ..agent.config_loading import shipped_agent_yaml

STAGES = ("distill", "dpo")


@dataclass
class StageConfig:
    epochs: int
    lr: float = 1e-4
    weight_decay: float = 0.0
    scheduler: str = "constant"  # constant | cosine
    init_from: Optional[str] = None  # checkpoint to start from (dpo: default = the distill stage's policy.pt)
    #: BatchNorm layers of the policy in eval mode (running statistics frozen) while training; None = True for
    #: the DPO stage, False otherwise.  DPO compares pi_theta with pi_ref, which always runs in eval mode; with
    #: batch statistics in pi_theta the two differ by BN noise even right after a refresh.
    freeze_batchnorm: Optional[bool] = None


@dataclass
class TrainConfig:
    """Paper defaults: 30 epochs distillation, then 10 epochs Safety DPO, AdamW 1e-4."""

    scenes: str
    pdms_cache: str
    out: str
    agent: str = field(default_factory=lambda: shipped_agent_yaml("drivedpo_agent_light"))  # package data
    agent_overrides: Dict[str, Any] = field(default_factory=dict)
    train_split: Optional[str] = "train"
    seed: int = 0
    batch_size: int = 16
    max_scenes: Optional[int] = None
    distill: StageConfig = field(default_factory=lambda: StageConfig(epochs=30))
    dpo: StageConfig = field(default_factory=lambda: StageConfig(epochs=10))
    progress: bool = True
    #: split of the held-out DPO diagnostics (scenes not trained on); None, or a split without scenes, = off
    heldout_split: Optional[str] = "val"
    heldout_max_scenes: Optional[int] = None

    @staticmethod
    def from_dict(d: Dict[str, Any], source: str = "<config>") -> "TrainConfig":
        """A validated config: every field's type and range (the bounds of :data:`TRAIN_BOUNDS`), ``out`` apart
        from ``scenes`` and ``pdms_cache``; ``ValueError("<source>: field '<name>': <reason>")`` otherwise."""
        d = dict(d)
        for k in ("scenes", "pdms_cache", "out"):
            if k not in d:
                raise ValueError(f"{source}: field '{k}': missing")
        known = set(TrainConfig.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"{source}: unknown fields {sorted(unknown)} (known: {sorted(known)})")
        for st in STAGES:
            if st in d and not isinstance(d[st], (dict, StageConfig)):
                raise ValueError(f"{source}: field '{st}': expected a mapping of stage fields, got {d[st]!r}")
            if st in d and isinstance(d[st], dict):
                sk = set(d[st]) - set(StageConfig.__dataclass_fields__)
                if sk:
                    raise ValueError(f"{source}: field '{st}': unknown keys {sorted(sk)}")
                d[st] = StageConfig(**{"epochs": 30 if st == "distill" else 10, **d[st]})
        cfg = TrainConfig(**d)
        _check_train_fields(cfg, source)
        return cfg

    def check_agent(self, source: str = "<config>") -> None:
        """Resolve and check the agent YAML with this config's overrides now (``agent_config.load_agent_yaml``:
        the bounded reader, the ``_target_`` allow-list, the argument names), before any work; a refused override
        is named as ``<source>: key 'agent_overrides.<key>'``, a problem of the YAML names the YAML."""
        from ..agent.config_loading import check_agent_config

        check_agent_config(self.agent, self.agent_overrides, source)

    @staticmethod
    def load(path: str) -> "TrainConfig":
        """The config of a YAML file, read with the bounded reader (``common.config_files``), validated
        (:meth:`from_dict`) and its agent checked (:meth:`check_agent`)."""
        from ..common.config_files import read_config_file

        d = read_config_file(path, what="train config")
        if not isinstance(d, dict):
            raise ValueError(f"{path}: expected a mapping of TrainConfig fields")
        cfg = TrainConfig.from_dict(d, path)
        cfg.check_agent(path)
        return cfg


#: upper bounds of the train config's sizes and counts, with the reason for each: a value above one is a typo or a
#: hostile file, never a run (docs/training.md, docs/reliability.md)
TRAIN_BOUNDS: Dict[str, tuple] = {
    "seed": (2**32 - 1, "numpy's and torch's seeds are 32-bit"),
    "batch_size": (65_536, "one batch of the light model at 65 536 scenes already needs ~3 GiB of features"),
    "max_scenes": (10_000_000, "ten million scenes is beyond any NAVSIM split (navtrain: ~100 000)"),
    "heldout_max_scenes": (10_000_000, "as max_scenes"),
    "epochs": (100_000, "the paper trains 30 + 10 epochs; 100 000 epochs is a typo"),
}
#: a learning rate above this diverges at once (AdamW; the paper: 1e-4)
MAX_LR = 10.0


def _check_int(source: str, name: str, v: Any, lo: int, optional: bool = False) -> None:
    if optional and v is None:
        return
    key = name.rsplit(".", 1)[-1]
    hi, why = TRAIN_BOUNDS[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{source}: field '{name}': must be an int{' or null' if optional else ''}, got {v!r}")
    if v < lo or v > hi:
        raise ValueError(f"{source}: field '{name}': must be in [{lo}, {hi}] ({why}), got {v}")


def _check_real(source: str, name: str, v: Any, lo: float, hi: float, strict_lo: bool = False) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v or v in (float("inf"), float("-inf")):
        raise ValueError(f"{source}: field '{name}': must be a finite number, got {v!r}")
    if v < lo or (strict_lo and v == lo) or v > hi:
        raise ValueError(f"{source}: field '{name}': must be in {'(' if strict_lo else '['}{lo}, {hi}], got {v!r}")


def _check_train_fields(cfg: "TrainConfig", source: str) -> None:
    for k in ("scenes", "pdms_cache", "out", "agent"):
        if not isinstance(getattr(cfg, k), str) or not getattr(cfg, k):
            raise ValueError(f"{source}: field '{k}': must be a non-empty path, got {getattr(cfg, k)!r}")
    if not isinstance(cfg.agent_overrides, dict):
        raise ValueError(f"{source}: field 'agent_overrides': must be a mapping, got {cfg.agent_overrides!r}")
    if cfg.train_split is not None and (not isinstance(cfg.train_split, str) or not cfg.train_split):
        raise ValueError(f"{source}: field 'train_split': must be a split name or null, got {cfg.train_split!r}")
    if not isinstance(cfg.progress, bool):
        raise ValueError(f"{source}: field 'progress': must be true or false, got {cfg.progress!r}")
    _check_int(source, "seed", cfg.seed, 0)
    _check_int(source, "batch_size", cfg.batch_size, 1)
    _check_int(source, "max_scenes", cfg.max_scenes, 1, optional=True)
    if cfg.heldout_split is not None and (not isinstance(cfg.heldout_split, str) or not cfg.heldout_split):
        raise ValueError(f"{source}: field 'heldout_split': must be a split name or null, got {cfg.heldout_split!r}")
    if cfg.heldout_split is not None and cfg.heldout_split == cfg.train_split:
        raise ValueError(f"{source}: field 'heldout_split': must differ from train_split ({cfg.train_split!r})")
    _check_int(source, "heldout_max_scenes", cfg.heldout_max_scenes, 1, optional=True)
    for st in STAGES:
        sc = getattr(cfg, st)
        _check_int(source, f"{st}.epochs", sc.epochs, 1)
        _check_real(source, f"{st}.lr", sc.lr, 0.0, MAX_LR, strict_lo=True)
        if (
            not isinstance(sc.weight_decay, (int, float))
            or isinstance(sc.weight_decay, bool)
            or not sc.weight_decay >= 0
            or sc.weight_decay == float("inf")
        ):
            raise ValueError(f"{source}: field '{st}.weight_decay': must be a number >= 0, got {sc.weight_decay!r}")
        if sc.scheduler not in ("constant", "cosine"):
            raise ValueError(f"{source}: field '{st}.scheduler': must be constant or cosine, got {sc.scheduler!r}")
        if sc.init_from is not None and (not isinstance(sc.init_from, str) or not sc.init_from.strip()):
            raise ValueError(
                f"{source}: field '{st}.init_from': must be a checkpoint path or null, got {sc.init_from!r} "
                "(an empty path would start from random weights)"
            )
        if sc.freeze_batchnorm is not None and not isinstance(sc.freeze_batchnorm, bool):
            raise ValueError(f"{source}: field '{st}.freeze_batchnorm': must be true, false or null")
    out = os.path.realpath(cfg.out)
    for k in ("scenes", "pdms_cache"):
        inp = os.path.realpath(getattr(cfg, k))
        if out == inp or out.startswith(inp + os.sep) or inp.startswith(out + os.sep):
            raise ValueError(
                f"{source}: field 'out': {cfg.out} is, holds or lies inside the {k} folder {getattr(cfg, k)} "
                "(a run directory is written and, with --force, replaced: never an input folder)"
            )
