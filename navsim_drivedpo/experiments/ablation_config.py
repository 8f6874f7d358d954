"""The ablation protocol's configuration (:class:`AblationConfig`) and its named presets.

Every field is validated in ``__post_init__``; a bad value raises ``ValueError("AblationConfig.<field>: <reason>")``
(YAML overrides: ``AblationConfig.from_dict`` also names unknown fields). The presets are documented in
docs/ablation.md, which gives the cost measurements behind the ``proving-ground`` sizes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple

from ..agent.config_loading import shipped_agent_yaml

#: the shipped light agent YAML (package data: a non-editable install finds it too)
LIGHT_AGENT = shipped_agent_yaml("drivedpo_agent_light")

#: (variant, paradigm, supervision) in table order; ``control`` = ``unified`` continued for the DPO epochs
VARIANTS: Tuple[Tuple[str, str, str], ...] = (
    ("imitation", "policy", "human only (w1 = 1, w2 = 0: target = Sim)"),
    ("rule", "policy", "rule only (w1 = 0, w2 = 1: target ∝ PDMS)"),
    ("unified", "policy", "both (w1 = 0.1, w2 = 1) = w/o DPO"),
    ("unified_xyth", "policy", "both, Sim over (x, y, θ) (paper) instead of (x, y)"),
    ("score", "score learning", "per-metric heads (Hydra-MDP style)"),
    ("control", "policy", "unified + a second stage of distillation, the DPO stage's schedule (equal epochs)"),
    ("dpo_vanilla", "policy", "unified + Safety DPO, vanilla rejection"),
    ("dpo_distance", "policy", "unified + Safety DPO, distance-based rejection"),
    ("dpo_imitation", "policy", "unified + Safety DPO, imitation-based rejection"),
    ("dpo_mode", "policy", "unified + Safety DPO, rejected = the policy's own unsafe decision (ours, not the paper's)"),
)
VARIANT_NAMES = tuple(v for v, _, _ in VARIANTS)
#: what a preset runs unless ``variants`` says otherwise: the paper's Tables 3 and 4 and the control.
#: ``unified_xyth`` (the Sim metric question) and ``dpo_mode`` (a rejection rule of ours) are supplementary runs:
#: ``--variants unified_xyth,dpo_mode`` (or ``all``)
SUPPLEMENTARY_VARIANTS = ("unified_xyth", "dpo_mode")
DEFAULT_VARIANTS = tuple(v for v in VARIANT_NAMES if v not in SUPPLEMENTARY_VARIANTS)
#: the learning-rate schedules a stage may use (``training.trainer.StageConfig.scheduler``)
SCHEDULERS = ("constant", "cosine")
#: ``fixed``: the Tables 3 / 4 protocol (experiments/ablation.py); ``converged``: Safety DPO from a distillation
#: start chosen on val by the plateau rule, against its equal-compute control (experiments/converged.py)
PROTOCOLS = ("fixed", "converged")
#: how the converged protocol chooses its start (AblationConfig.start_rule)
START_RULES = ("plateau", "cap")
#: the variants the ``converged`` protocol runs: the control and the DPO variants (all from the converged start)
CONVERGED_VARIANTS = ("control", "dpo_vanilla", "dpo_distance", "dpo_imitation", "dpo_mode")
#: variants that start from the same seed's ``unified`` policy (a second stage of ``dpo_epochs``)
FROM_UNIFIED = ("control", "dpo_vanilla", "dpo_distance", "dpo_imitation", "dpo_mode")


def _fail(name: str, reason: str) -> None:
    raise ValueError(f"AblationConfig.{name}: {reason}")


def _int(name: str, v: Any, lo: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        _fail(name, f"must be an int, got {v!r} ({type(v).__name__})")
    if v < lo:
        _fail(name, f"must be >= {lo}, got {v!r}")
    return int(v)


#: upper bounds of the sizes and counts of an ablation config, with the reason for each (docs/ablation.md): a value
#: above one is a typo or a hostile file (``suite_scenes: 1000000000000`` would build a list of 10**12 scenes), never a
#: run; checked in ``__post_init__``, before any work
UPPER_BOUNDS: Dict[str, Tuple[float, str]] = {
    "suite_scenes": (200_000, "the proving ground has 2 880 scenes; NAVSIM's navtrain split has ~100 000"),
    "pool_trajectories": (2_000_000, "k-means holds the whole pool in memory (2e6 x 40 x 3 float64 = 1.9 GB)"),
    "anchors": (65_536, "the paper uses 8 192; every cached scene stores a row per anchor"),
    "dpo_sample_divisor": (65_536, "K = anchors / divisor must be >= 1"),
    "suite_seed": (2**32 - 1, "numpy seeds are 32-bit"),
    "pool_seed": (2**32 - 1, "numpy seeds are 32-bit"),
    "kmeans_seed": (2**32 - 1, "numpy seeds are 32-bit"),
    "replication_suite_seed": (2**32 - 1, "numpy seeds are 32-bit"),
    "seeds": (100, "each seed is a full training run of every variant; the protocol reports 3"),
    "distill_epochs": (10_000, "the paper trains 30 epochs; 10 000 is a typo"),
    "dpo_epochs": (10_000, "the paper trains 10 epochs; 10 000 is a typo"),
    "max_start_epochs": (10_000, "as distill_epochs"),
    "batch_size": (65_536, "one batch of 65 536 scenes' features is already several GiB"),
    "train_eval_scenes": (200_000, "as suite_scenes"),
    "replication_suite_scenes": (200_000, "as suite_scenes"),
    "workers": (256, "each worker is a process with its own model and data; beyond any one machine's cores"),
    "lr": (10.0, "AdamW diverges at once far below this (the paper: 1e-4)"),
    "dpo_lr": (10.0, "as lr"),
    "weight_decay": (1e3, "AdamW's decay multiplies lr; above this the weights are zeroed every step"),
    "heading_weight": (1e6, "m/rad; 1e6 makes Sim a heading-only measure"),
    "unified_w1": (1e6, "a weight of the log-similarity term (the paper: 0.1)"),
    "unified_w2": (1e6, "a weight of the log-PDMS term (the paper: 1.0)"),
    "plateau_tol": (1.0, "a PDMS difference: PDMS is in [0, 1]"),
    "target_effect": (1.0, "a PDMS difference: PDMS is in [0, 1]"),
}


def _check_upper_bounds(cfg: Any) -> None:
    for name, (hi, why) in UPPER_BOUNDS.items():
        v = getattr(cfg, name, None)
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v > hi:
            _fail(name, f"must be <= {hi:g} ({why}), got {v!r}")


def _float(name: str, v: Any, lo: float = 0.0, strict: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _fail(name, f"must be a real number, got {v!r} ({type(v).__name__})")
    v = float(v)
    if not v == v or v in (float("inf"), float("-inf")):
        _fail(name, f"must be finite, got {v!r}")
    if v < lo or (strict and v == lo):
        _fail(name, f"must be {'>' if strict else '>='} {lo}, got {v!r}")
    return v


@dataclass
class AblationConfig:
    """One ablation protocol run. Sizes: ``suite_scenes`` scenes of seed ``suite_seed`` (70/15/15 train / val /
    test per family, ``synthetic.generator.split_of``); the vocabulary is k-means (``anchors`` = N) of
    ``pool_trajectories`` human drives of the *other* seed ``pool_seed`` (no evaluated scene in the pool);
    Safety DPO samples K = N / ``dpo_sample_divisor`` anchors (paper: 8192 / 1024 = 8)."""

    name: str = "custom"
    suite_scenes: int = 2880
    suite_seed: int = 0
    pool_seed: int = 1000
    pool_trajectories: int = 12288
    anchors: int = 1024
    dpo_sample_divisor: int = 8
    kmeans_seed: int = 0
    seeds: int = 3
    distill_epochs: int = 5
    dpo_epochs: int = 2
    batch_size: int = 16
    lr: float = 1e-4
    dpo_lr: float = 1e-4
    weight_decay: float = 0.01
    #: per stage, restarted at each stage: cosine anneals the rate to 0 at the stage's last step, so the policy a
    #: stage ends with is not one noisy step of a constant-rate walk (docs/ablation.md: with the constant rate,
    #: 2 more epochs changed 79-91 % of the test decisions and moved test PDMS by up to +-0.05 per seed)
    scheduler: str = "cosine"
    heading_weight: float = 1.0  # m/rad, the unified_xyth variant's heading term in Sim
    unified_w1: float = 0.1
    unified_w2: float = 1.0
    agent: str = LIGHT_AGENT
    agent_overrides: Dict[str, Any] = field(default_factory=dict)
    train_eval_scenes: Optional[int] = None  # None = every train scene (evaluation is a cache lookup, cheap)
    workers: int = 2
    variants: List[str] = field(default_factory=lambda: list(DEFAULT_VARIANTS))
    references: bool = True  # PDM-Closed and human rows on the test split (evaluate_agent)
    protocol: str = "fixed"
    #: converged protocol: the start is the first step (the unified run, then cycles of ``dpo_epochs`` more
    #: distillation epochs) after which one more cycle raises the mean val PDMS over seeds by less than this
    plateau_tol: float = 0.005
    #: converged protocol: no start beyond this many distillation epochs (the cap; its control adds one cycle)
    max_start_epochs: int = 30
    #: converged protocol: how the start is chosen: "plateau" (the rule above, on val, within the cap) or "cap"
    #: (the start is the last step within ``max_start_epochs``, e.g. the paper's 30 epochs, whatever val does)
    start_rule: str = "plateau"
    #: converged protocol: the effect (PDMS) the power calculation is stated for
    target_effect: float = 0.01
    #: a replication test split: the test-split scenes of a suite of ``replication_suite_scenes`` scenes of this
    #: seed (never trained on, never used for a choice), scored like test; None = none
    replication_suite_seed: Optional[int] = None
    replication_suite_scenes: int = 0

    def __post_init__(self) -> None:
        _check_upper_bounds(self)  # first: no other check (or work) sees a size beyond its bound
        # then field by field, in this order (the first bad field is the one named)
        self._check_data()
        self._check_schedule()
        self._check_agent()
        self._check_runs()
        self._check_protocol()

    def _check_data(self) -> None:
        """The suite, pool, vocabulary and K (what the data fingerprint depends on)."""
        if not isinstance(self.name, str) or not self.name:
            _fail("name", f"must be a non-empty string, got {self.name!r}")
        self.suite_scenes = _int("suite_scenes", self.suite_scenes, 6)
        self.suite_seed = _int("suite_seed", self.suite_seed, 0)
        self.pool_seed = _int("pool_seed", self.pool_seed, 0)
        if self.pool_seed == self.suite_seed:
            _fail(
                "pool_seed",
                f"must differ from suite_seed ({self.suite_seed}): the pool must be disjoint from the evaluated scenes",
            )
        self.pool_trajectories = _int("pool_trajectories", self.pool_trajectories, 1)
        self.anchors = _int("anchors", self.anchors, 8)
        self.dpo_sample_divisor = _int("dpo_sample_divisor", self.dpo_sample_divisor, 1)
        if self.anchors % self.dpo_sample_divisor:
            _fail(
                "anchors",
                f"must be a multiple of dpo_sample_divisor ({self.dpo_sample_divisor}) so that K = N / "
                f"{self.dpo_sample_divisor} "
                f"is an integer, got {self.anchors}",
            )
        if self.pool_trajectories < self.anchors:
            _fail("pool_trajectories", f"must be >= anchors ({self.anchors}) for k-means, got {self.pool_trajectories}")
        self.kmeans_seed = _int("kmeans_seed", self.kmeans_seed, 0)

    def _check_schedule(self) -> None:
        """Seeds, epochs, batch, optimiser, schedule and the unified target's weights."""
        self.seeds = _int("seeds", self.seeds, 1)
        self.distill_epochs = _int("distill_epochs", self.distill_epochs, 1)
        self.dpo_epochs = _int("dpo_epochs", self.dpo_epochs, 1)
        self.batch_size = _int("batch_size", self.batch_size, 1)
        self.lr = _float("lr", self.lr, 0.0, strict=True)
        self.dpo_lr = _float("dpo_lr", self.dpo_lr, 0.0, strict=True)
        self.weight_decay = _float("weight_decay", self.weight_decay)
        if self.scheduler not in SCHEDULERS:
            _fail("scheduler", f"must be one of {SCHEDULERS}, got {self.scheduler!r}")
        self.heading_weight = _float("heading_weight", self.heading_weight, 0.0, strict=True)
        self.unified_w1 = _float("unified_w1", self.unified_w1)
        self.unified_w2 = _float("unified_w2", self.unified_w2)
        if self.unified_w1 == 0.0 or self.unified_w2 == 0.0:
            _fail("unified_w1", "unified uses both signals: unified_w1 and unified_w2 must both be > 0")

    def _check_agent(self) -> None:
        """The agent YAML and its overrides (the protocol sets the vocabulary, cache, checkpoints and loss)."""
        if not isinstance(self.agent, str) or not os.path.exists(self.agent):
            _fail("agent", f"agent YAML not found: {self.agent!r}")
        if not isinstance(self.agent_overrides, dict):
            _fail(
                "agent_overrides",
                f"must be a mapping of DriveDPOAgent arguments, got {type(self.agent_overrides).__name__}",
            )
        for k in ("vocabulary_path", "pdms_cache_path", "checkpoint_path", "init_checkpoint_path", "loss"):
            if k in self.agent_overrides:
                _fail("agent_overrides", f"'{k}' is set by the protocol, not by the config")

    def _check_runs(self) -> None:
        """Train evaluation subset, workers, variants (normalised to table order), references."""
        if self.train_eval_scenes is not None:
            self.train_eval_scenes = _int("train_eval_scenes", self.train_eval_scenes, 1)
        self.workers = _int("workers", self.workers, 1)
        if self.variants in ("all", ["all"]):
            self.variants = list(VARIANT_NAMES)
        if not isinstance(self.variants, (list, tuple)) or not self.variants:
            _fail("variants", f"must be a non-empty list of {VARIANT_NAMES}, got {self.variants!r}")
        unknown = [v for v in self.variants if v not in VARIANT_NAMES]
        if unknown:
            _fail("variants", f"unknown {unknown} (known: {', '.join(VARIANT_NAMES)})")
        self.variants = [v for v in VARIANT_NAMES if v in self.variants]  # table order, no duplicates
        if not isinstance(self.references, bool):
            _fail("references", f"must be a bool, got {self.references!r}")

    def _check_protocol(self) -> None:
        """The protocol and the converged protocol's fields (plateau rule, cap, power target, replication)."""
        if self.protocol not in PROTOCOLS:
            _fail("protocol", f"must be one of {PROTOCOLS}, got {self.protocol!r}")
        self.plateau_tol = _float("plateau_tol", self.plateau_tol, 0.0, strict=True)
        if self.start_rule not in START_RULES:
            _fail("start_rule", f"must be one of {START_RULES}, got {self.start_rule!r}")
        self.max_start_epochs = _int("max_start_epochs", self.max_start_epochs, 1)
        if self.protocol == "converged" and self.max_start_epochs < self.distill_epochs:
            _fail("max_start_epochs", f"must be >= distill_epochs ({self.distill_epochs}), got {self.max_start_epochs}")
        self.target_effect = _float("target_effect", self.target_effect, 0.0, strict=True)
        if self.replication_suite_seed is not None:
            self.replication_suite_seed = _int("replication_suite_seed", self.replication_suite_seed, 0)
            if self.replication_suite_seed in (self.suite_seed, self.pool_seed):
                _fail(
                    "replication_suite_seed",
                    f"must differ from suite_seed ({self.suite_seed}) and pool_seed ({self.pool_seed}), got "
                    f"{self.replication_suite_seed}",
                )
            self.replication_suite_scenes = _int("replication_suite_scenes", self.replication_suite_scenes, 6)
        if self.protocol == "converged":
            bad = [v for v in self.variants if v not in CONVERGED_VARIANTS]
            if bad:
                _fail("variants", f"the converged protocol runs only {CONVERGED_VARIANTS}, got {bad}")
            if "control" not in self.variants:
                _fail("variants", "the converged protocol needs the control (every table is paired against it)")

    @property
    def dpo_samples(self) -> int:
        """K, anchors sampled per scene for the DPO pairs."""
        return self.anchors // self.dpo_sample_divisor

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        d["dpo_samples"] = self.dpo_samples
        return d

    def data_fingerprint(self) -> str:
        """Hash of the fields the data (suite, pool, vocabulary, cache, features) depends on."""
        keys = ("suite_scenes", "suite_seed", "pool_seed", "pool_trajectories", "anchors", "kmeans_seed")
        return _sha({k: getattr(self, k) for k in keys})

    def run_fingerprint(self) -> str:
        """Hash of everything a (variant, seed) run's result depends on (data, schedule, agent)."""
        keys = (
            "distill_epochs",
            "dpo_epochs",
            "batch_size",
            "lr",
            "dpo_lr",
            "weight_decay",
            "scheduler",
            "heading_weight",
            "unified_w1",
            "unified_w2",
            "agent_overrides",
            "dpo_sample_divisor",
            "train_eval_scenes",
        )
        with open(self.agent, "rb") as fh:
            agent_sha = hashlib.sha256(fh.read()).hexdigest()
        return _sha({"data": self.data_fingerprint(), "agent": agent_sha, **{k: getattr(self, k) for k in keys}})

    @staticmethod
    def from_dict(d: Dict[str, Any], source: str = "<config>") -> "AblationConfig":
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a mapping of AblationConfig fields")
        known = set(AblationConfig.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"{source}: unknown fields {unknown} (known: {sorted(known)})")
        try:
            cfg = AblationConfig(**d)
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None
        from ..agent.config_loading import check_agent_config

        # the agent YAML and its overrides resolved and checked now, before the suite, vocabulary and cache work
        check_agent_config(cfg.agent, cfg.agent_overrides, source)
        return cfg


def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


#: named presets (docs/ablation.md); ``tiny`` runs the whole protocol in well under a minute (tests)
PRESETS: Dict[str, Dict[str, Any]] = {
    "proving-ground": dict(name="proving-ground"),  # the dataclass defaults; sizes justified in docs/ablation.md
    "tiny": dict(
        name="tiny",
        suite_scenes=42,  # 7 per family: 5 train / 1 val / 1 test
        pool_trajectories=96,
        anchors=64,
        seeds=2,
        distill_epochs=2,
        dpo_epochs=1,
        batch_size=8,
        references=True,
        variants=list(VARIANT_NAMES),
    ),
    # Safety DPO after converged distillation (docs/ablation.md, "dpo-converged"), sized for 2 shared CPU cores:
    # half the proving-ground suite (1,008 train scenes), the light LiDAR-only model (half the C&L model's cost per
    # sample), N = 512 anchors from 6,144 pool humans (the paper's ~12 per anchor), K = N / 8 = 64; a start chosen
    # on val by the plateau rule (8 epochs, then cycles of 2, start capped at the paper's 30 epochs; a cap of 10 never
    # let the rule fire, docs/ablation.md); the DPO stage = one cycle (2 epochs); 3 seeds; a replication test split
    # (the 108 test scenes of a 720-scene suite of seed 1)
    "dpo-converged": dict(
        name="dpo-converged",
        protocol="converged",
        suite_scenes=1440,
        anchors=512,
        pool_trajectories=6144,
        agent_overrides={"config": {"preset": "light", "use_camera": False}},
        distill_epochs=8,
        dpo_epochs=2,
        max_start_epochs=30,
        seeds=3,
        variants=list(CONVERGED_VARIANTS),
        references=False,
        replication_suite_seed=1,
        replication_suite_scenes=720,
    ),
    # the same protocol on the tiny suite (tests): 2 epochs, then cycles of 1, start capped at 4
    "tiny-converged": dict(
        name="tiny-converged",
        protocol="converged",
        suite_scenes=42,
        pool_trajectories=96,
        anchors=64,
        seeds=2,
        distill_epochs=2,
        dpo_epochs=1,
        max_start_epochs=4,
        batch_size=8,
        variants=list(CONVERGED_VARIANTS),
        references=False,
        replication_suite_seed=1,
        replication_suite_scenes=42,
        workers=1,  # one process: the tiny runs are seconds each, not worth spawning workers
    ),
}


def preset(name: str, **overrides: Any) -> AblationConfig:
    if name not in PRESETS:
        raise ValueError(f"--preset: unknown '{name}' (known: {', '.join(PRESETS)})")
    return AblationConfig.from_dict({**PRESETS[name], **overrides}, f"preset '{name}'")


def load_config(name: Optional[str], path: Optional[str] = None, **overrides: Any) -> AblationConfig:
    """A preset (``name``), updated by the YAML mapping at ``path`` and then by ``overrides`` (None values ignored)."""
    if name and name not in PRESETS:
        raise ValueError(f"--preset: unknown '{name}' (known: {', '.join(PRESETS)})")
    d: Dict[str, Any] = dict(PRESETS[name]) if name else {}
    if path:
        from ..common.config_files import read_config_file

        y = read_config_file(path, what="ablation config")  # bounded: a FIFO, aliases, tags, nesting refused
        if not isinstance(y, dict):
            raise ValueError(f"{path}: expected a mapping of AblationConfig fields")
        d.update(y)
    d.update({k: v for k, v in overrides.items() if v is not None})
    return AblationConfig.from_dict(d, path or (f"preset '{name}'" if name else "<config>"))
