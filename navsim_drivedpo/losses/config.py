"""Configuration dataclasses for the DriveDPO training losses.

Every config validates itself in ``__post_init__`` and raises a ``ValueError`` whose message
starts with ``<ClassName>.<field>`` so a bad YAML entry is easy to find.

Defaults and why
----------------
``DistillationConfig`` (paper §4.2, unified policy distillation)
    * ``w1 = 0.1``, ``w2 = 1.0``: the paper's weights of ``log Sim`` and ``log PDMS``.
    * ``pdms_log_floor = log(1e-6) ≈ -13.82``: ``log PDMS`` is clamped from below at this
      value, i.e. every PDMS below 1e-6 (in particular PDMS = 0 from a collision / off-road
      anchor) is treated as 1e-6.  With ``w2 = 1`` a failed anchor is therefore 1e-6 times less
      likely than a perfect one at the same distance; since ``w1 · log Sim`` changes by
      ``w1 · Δd``, a failed anchor only beats a perfect anchor that is ~138 m (Frobenius, over
      all poses) further from the human trajectory.  This keeps failed anchors practically
      excluded while keeping every quantity finite, and keeps the imitation ordering *among*
      failed anchors (used when every anchor fails: the target falls back to the tempered
      similarity ``softmax(-w1 · d)``).
    * ``use_heading = False``: the distance uses x, y of every pose only (heading excluded);
      ``heading_weight = 1.0`` m/rad is used only when ``use_heading`` is True.

``SafetyDPOConfig`` (paper §4.3, Safety DPO)
    * ``num_samples = 1024``, ``tau = 0.3``, ``beta = 0.1``, ``rejection = "imitation"``: paper.
    * ``with_replacement = False``: K = 1024 *distinct* anchors per sample.  A peaked policy
      sampled with replacement returns few distinct anchors, which starves the rejected-anchor
      search (few anchors with PDMS < tau among them); without replacement every draw is a new
      candidate.  Sampling without replacement is done with the Gumbel-top-k trick (exactly
      equivalent to sequential multinomial sampling without replacement, robust to probabilities
      that underflow to 0).  If K > N without replacement, all N anchors are taken.
    * ``kl_weight = 0.01`` on KL(π_θ ‖ π_ref) (the usual RLHF direction, "reverse" KL, mode
      seeking; computed exactly over the N anchors).  DPO on a softmax policy only moves the
      logits of the two anchors of each pair directly (the normaliser cancels in the log-ratio
      difference), so a small explicit KL keeps the rest of the distribution near π_ref between
      reference refreshes.  It is 0 at the start of every refresh period (π_θ = π_ref), so a
      small weight does not fight the DPO signal early; ``0.0`` gives plain DPO + distillation.
    * ``distill_weight = 0.1``: the stage-1 distillation loss kept as a small auxiliary, a
      restoring force that stops DPO from moving probability mass onto anchors that neither
      pair member covers (the known DPO failure of lowering the chosen and rejected likelihood
      together).  At weight 1.0 it dominates the update: the DPO gradient on the
      logits at margin 0 is only ``β/2 = 0.05`` per pair, while a light model is never at the
      distillation optimum (the stage-1 loss is still falling), so the DPO stage mostly
      continued distillation.  Measured (docs/reports/2026-12-15-training-dpo-diagnostics.md): the held-out
      log-ratio gap that DPO adds over a β→0 control was 0.47 nats with 1.0 and 0.89 with 0.1.
    * ``reference_refresh_epochs = 1``: π_ref := π_θ every epoch (the paper's iterative DPO).
      The loss functions never refresh anything themselves; the trainer reads this field.

``ScoreLearningConfig`` (Hydra-MDP-style baseline, paper Table 3 ID-2)
    * training: BCE weight 1.0 for each of NC, DAC, EP, TTC, C and imitation weight 1.0
      (equal weighting, no metric privileged); ``imitation_sigma = 1.0`` m² in the soft target
      ``softmax(-d² / sigma)`` (d = Frobenius xy distance over all poses, metres).
    * inference: ``score = w_imi · log_softmax(imi) + Σ_m w_m · log σ(logit_m)`` with
      ``w_imi = 0.1`` (same weight imitation gets in the DriveDPO target) and
      ``NC = DAC = 1``, ``EP = TTC = 5/12``, ``C = 2/12``.  With these metric weights the metric
      part is the log of the PDMS formula with its weighted *arithmetic* mean
      (5·EP + 5·TTC + 2·C)/12 replaced by the weighted *geometric* mean — a lower bound of
      log PDMS (Jensen) that keeps the multiplicative NC / DAC gates exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, Mapping

from ..scoring.metric_sets import TAU, V1_1

__all__ = ["REJECTION_STRATEGIES", "SUBSCORE_NAMES", "DistillationConfig", "SafetyDPOConfig", "ScoreLearningConfig"]

#: Rejected-anchor strategies of Safety DPO (paper Table 4).
REJECTION_STRATEGIES = ("imitation", "distance", "vanilla", "mode")

#: Canonical short names of the PDM sub-scores, in PDMS order (scoring.metric_sets).
SUBSCORE_NAMES = V1_1.score_inputs

DEFAULT_PDMS_LOG_FLOOR = math.log(1e-6)


def _fail(owner: str, name: str, reason: str) -> None:
    raise ValueError(f"{owner}.{name}: {reason}")


def _real(owner: str, name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(owner, name, f"must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        _fail(owner, name, f"must be finite, got {value!r}")
    return value


def _non_negative(owner: str, name: str, value) -> float:
    value = _real(owner, name, value)
    if value < 0.0:
        _fail(owner, name, f"must be >= 0, got {value!r}")
    return value


def _positive(owner: str, name: str, value) -> float:
    value = _real(owner, name, value)
    if value <= 0.0:
        _fail(owner, name, f"must be > 0, got {value!r}")
    return value


def _positive_int(owner: str, name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(owner, name, f"must be an int, got {value!r} ({type(value).__name__})")
    if value < 1:
        _fail(owner, name, f"must be >= 1, got {value!r}")
    return int(value)


def _boolean(owner: str, name: str, value) -> bool:
    if not isinstance(value, bool):
        _fail(owner, name, f"must be a bool, got {value!r} ({type(value).__name__})")
    return value


def _metric_weights(owner: str, name: str, value) -> Dict[str, float]:
    if not isinstance(value, Mapping):
        _fail(owner, name, f"must be a mapping with keys {SUBSCORE_NAMES}, got {value!r}")
    keys = set(value.keys())
    if keys != set(SUBSCORE_NAMES):
        missing = sorted(set(SUBSCORE_NAMES) - keys)
        extra = sorted(str(k) for k in keys - set(SUBSCORE_NAMES))
        _fail(owner, name, f"keys must be exactly {SUBSCORE_NAMES} (missing {missing}, unknown {extra})")
    return {k: _non_negative(owner, f"{name}[{k!r}]", value[k]) for k in SUBSCORE_NAMES}


@dataclass
class DistillationConfig:
    """Unified policy distillation target ``p_unified = softmax(w1·log Sim + w2·log PDMS)``.

    Attributes:
        w1: weight of the log imitation similarity ``log Sim`` (>= 0).
        w2: weight of ``log PDMS`` (>= 0).  ``w1`` and ``w2`` may not both be 0.
        pdms_log_floor: lower clamp of ``log PDMS`` (finite, < 0).  Default ``log(1e-6)``.
        use_heading: include the heading of every pose in the trajectory distance.
        heading_weight: metres per radian of heading error when ``use_heading`` (>= 0).
    """

    w1: float = 0.1
    w2: float = 1.0
    pdms_log_floor: float = DEFAULT_PDMS_LOG_FLOOR
    use_heading: bool = False
    heading_weight: float = 1.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        self.w1 = _non_negative(owner, "w1", self.w1)
        self.w2 = _non_negative(owner, "w2", self.w2)
        if self.w1 == 0.0 and self.w2 == 0.0:
            _fail(owner, "w1", "w1 and w2 are both 0: the target would be uniform over all anchors")
        self.pdms_log_floor = _real(owner, "pdms_log_floor", self.pdms_log_floor)
        if self.pdms_log_floor >= 0.0:
            _fail(owner, "pdms_log_floor", f"must be < 0 (it is a log-probability floor), got {self.pdms_log_floor!r}")
        self.use_heading = _boolean(owner, "use_heading", self.use_heading)
        self.heading_weight = _non_negative(owner, "heading_weight", self.heading_weight)


@dataclass
class SafetyDPOConfig:
    """Safety DPO fine-tuning (pairs from K on-policy samples, DPO + KL + distillation).

    Attributes:
        num_samples: K, anchors drawn from π_θ per sample (>= 1; capped at N without replacement).
        with_replacement: multinomial sampling with replacement (True) or without (False).
        rejection: ``"imitation"`` | ``"distance"`` | ``"vanilla"`` | ``"mode"`` (ours; see ``safety_dpo``).
        tau: PDMS threshold; an anchor is "unsafe" (eligible as rejected) iff PDMS < tau.
        beta: DPO temperature β (> 0).
        kl_weight: λ_kl on KL(π_θ ‖ π_ref) (>= 0).
        distill_weight: λ_distill on the distillation loss KL(p_unified ‖ π_θ) (>= 0).
        reference_refresh_epochs: trainer hint, π_ref := π_θ every this many epochs (>= 1).
        distillation: the target used to rank samples (chosen = max p_unified) and for the
            auxiliary loss; its distance settings are also the "imitation" distance.
    """

    num_samples: int = 1024
    with_replacement: bool = False
    rejection: str = "imitation"
    tau: float = TAU
    beta: float = 0.1
    kl_weight: float = 0.01
    distill_weight: float = 0.1
    reference_refresh_epochs: int = 1
    distillation: DistillationConfig = field(default_factory=DistillationConfig)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        self.num_samples = _positive_int(owner, "num_samples", self.num_samples)
        self.with_replacement = _boolean(owner, "with_replacement", self.with_replacement)
        if self.rejection not in REJECTION_STRATEGIES:
            _fail(owner, "rejection", f"must be one of {REJECTION_STRATEGIES}, got {self.rejection!r}")
        self.tau = _real(owner, "tau", self.tau)
        if not 0.0 < self.tau <= 1.0:
            _fail(owner, "tau", f"must be in (0, 1], got {self.tau!r}")
        self.beta = _positive(owner, "beta", self.beta)
        self.kl_weight = _non_negative(owner, "kl_weight", self.kl_weight)
        self.distill_weight = _non_negative(owner, "distill_weight", self.distill_weight)
        self.reference_refresh_epochs = _positive_int(owner, "reference_refresh_epochs", self.reference_refresh_epochs)
        if isinstance(self.distillation, Mapping):
            self.distillation = DistillationConfig(**self.distillation)
        if not isinstance(self.distillation, DistillationConfig):
            _fail(owner, "distillation", f"must be a DistillationConfig, got {type(self.distillation).__name__}")


def _default_train_weights() -> Dict[str, float]:
    return {k: 1.0 for k in V1_1.score_inputs}


def _default_inference_weights() -> Dict[str, float]:
    ms = V1_1  # the PDMS weights
    return {**{k: 1.0 for k in ms.multipliers}, **{k: ms.weights[k] / ms.total_weight for k in ms.weighted}}


@dataclass
class ScoreLearningConfig:
    """Hydra-MDP-style score-learning baseline.

    Attributes:
        metric_weights: BCE-with-logits weight per sub-score head (keys ``nc dac ep ttc c``).
        imitation_weight: weight of the imitation cross-entropy (>= 0).
        imitation_sigma: σ (m²) of the imitation soft target ``softmax(-d² / σ)`` (> 0).
        inference_imitation_weight: w_imi in the inference score (>= 0).
        inference_metric_weights: w_m in the inference score (keys ``nc dac ep ttc c``).
    """

    metric_weights: Dict[str, float] = field(default_factory=_default_train_weights)
    imitation_weight: float = 1.0
    imitation_sigma: float = 1.0
    inference_imitation_weight: float = 0.1
    inference_metric_weights: Dict[str, float] = field(default_factory=_default_inference_weights)

    def __post_init__(self) -> None:
        owner = type(self).__name__
        self.metric_weights = _metric_weights(owner, "metric_weights", self.metric_weights)
        self.imitation_weight = _non_negative(owner, "imitation_weight", self.imitation_weight)
        if self.imitation_weight == 0.0 and all(w == 0.0 for w in self.metric_weights.values()):
            _fail(owner, "imitation_weight", "imitation_weight and every metric weight are 0: nothing to learn")
        self.imitation_sigma = _positive(owner, "imitation_sigma", self.imitation_sigma)
        self.inference_imitation_weight = _non_negative(
            owner, "inference_imitation_weight", self.inference_imitation_weight
        )
        self.inference_metric_weights = _metric_weights(
            owner, "inference_metric_weights", self.inference_metric_weights
        )
        if self.inference_imitation_weight == 0.0 and all(w == 0.0 for w in self.inference_metric_weights.values()):
            _fail(owner, "inference_imitation_weight", "every inference weight is 0: the score would be constant")
