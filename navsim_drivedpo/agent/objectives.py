"""The three training objectives of :class:`~.drivedpo_agent.DriveDPOAgent`, one object each.

The agent picks one from its YAML ``loss:`` key (:func:`build_objective`) and delegates to it:

* :class:`DistillationObjective` (``loss: distill``, paper stage 1): unified policy distillation
  KL(p_unified || pi).
* :class:`SafetyDPOObjective` (``loss: dpo``, paper stage 2): Safety DPO (+ KL to the reference +
  distillation) against a frozen copy of the policy that the objective owns (``reference``), refreshed
  by :meth:`SafetyDPOObjective.refresh`; it also owns the CPU generator that samples the preference
  pairs (:meth:`~Objective.rng_state` / :meth:`~Objective.set_rng_state` for resumable training).
* :class:`ScoreLearningObjective` (``loss: score``): the Hydra-MDP-style score-learning baseline; it owns
  :class:`~.score_heads.ScoreHeads` (one sigmoid head per sub-score on the decoder's per-anchor
  features, read with a forward hook on ``policy.decoder``), and the selected anchor becomes the argmax
  of the score-learning inference score (:meth:`~Objective.predict`).

Common API (:class:`Objective`)::

    loss(features, targets, predictions) -> Tensor   one scalar; its parts in ``last_terms``
    target_builders() -> [builder]                   the targets ``loss`` reads
    predict(predictions) -> predictions              what the objective adds to ``forward``'s output
    modules() -> {name: nn.Module}                   modules it owns; the agent registers them under
                                                     these names, which are the checkpoint keys
                                                     (``reference_policy.*``, ``score_heads.*``)
    set_anchors(anchors)                             (re)bind to the vocabulary (:class:`LossAnchors`)
    training_callbacks(), rng_state(), set_rng_state(state), reference, refresh(policy)

Frames and units: anchors and human trajectories are rear-axle poses (x [m], y [m], heading [rad]) in
the current ego frame. Imitation distances compare ``LossAnchors.anchors`` with the human target
``targets["trajectory"]`` (8 poses at 0.5 s) when ``LossAnchors.on_2hz``, else with
``targets["anchor_trajectory"]`` (the human poses at the anchor timestamps).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, ClassVar, Dict, List, Optional

import torch
from torch import Tensor, nn

from ..scoring.metric_sets import V1_1
from ..losses import (
    DistillationConfig,
    SafetyDPOConfig,
    SafetyDPOLoss,
    ScoreLearningConfig,
    score_learning_loss,
    score_learning_select,
    unified_distillation_loss,
)
from ._navsim import lightning_callback_base
from .score_heads import ScoreHeads
from .targets import SCORE_KEYS as _SCORE_KEYS  # nc, dac, ddc, ep, ttc, c, pdms
from .targets import ScoreTargetBuilder, TrajectoryTargetBuilder

__all__ = [
    "LOSSES",
    "LossAnchors",
    "ScoreData",
    "Objective",
    "DistillationObjective",
    "SafetyDPOObjective",
    "ScoreLearningObjective",
    "build_objective",
]

#: the YAML ``loss:`` values
LOSSES = ("distill", "dpo", "score")
_REQUIRED_SCORES = V1_1.score_inputs  # the PDMS inputs: nc, dac, ep, ttc, c


@dataclass(frozen=True)
class LossAnchors:
    """The vocabulary as the objectives see it (rebuilt by the agent whenever its vocabulary changes).

    anchors: (N, T_loss, 3) float32 CPU tensor, the anchor poses compared with the human trajectory.
    on_2hz: True when ``anchors`` are the 2 Hz poses compared with ``targets["trajectory"]``.
    num_poses / interval: the anchors' own sampling (what the trajectory target builder interpolates to).
    vocabulary_sha256: identifies the vocabulary (``anchors.vocabulary.vocabulary_hash``; checked against the
    score cache); vocabulary_source: where it came from (its file), for that error.
    """

    anchors: Tensor
    on_2hz: bool
    num_poses: int
    interval: float
    vocabulary_sha256: str
    vocabulary_source: str = ""

    @property
    def num_anchors(self) -> int:
        return int(self.anchors.shape[0])


@dataclass(frozen=True)
class ScoreData:
    """Where the per-anchor PDM scores of the training targets come from: an in-memory ``source``
    (``.get(token)``) or a ``pdms_cache_path`` (``navsim_drivedpo.caches.PDMSCache``, opened lazily)."""

    pdms_cache_path: Optional[str] = None
    source: Any = None


class Objective:
    """Base class: what the three objectives share (targets, human trajectory, score lookup)."""

    #: the YAML ``loss:`` value
    name: ClassVar[str] = ""

    def __init__(self, scores: ScoreData):
        self.scores = scores
        self.last_terms: Dict[str, float] = {}
        self._anchors: Optional[LossAnchors] = None
        self._on_device: Dict[torch.device, Tensor] = {}

    # ------------------------------------------------------------------------------- vocabulary
    def set_anchors(self, anchors: LossAnchors) -> None:
        """Bind to the (new) vocabulary."""
        self._anchors = anchors
        self._on_device = {}

    @property
    def loss_anchors(self) -> LossAnchors:
        if self._anchors is None:
            raise RuntimeError(f"{type(self).__name__}: set_anchors() was not called")
        return self._anchors

    def anchors_on(self, device: torch.device) -> Tensor:
        """The loss anchors on ``device`` (cached per device)."""
        if device not in self._on_device:
            self._on_device[device] = self.loss_anchors.anchors.to(device)
        return self._on_device[device]

    # ---------------------------------------------------------------------------------- targets
    def target_builders(self) -> List[Any]:
        """The human trajectory and the per-anchor scores (every objective needs both)."""
        a = self.loss_anchors
        if self.scores.source is None and not self.scores.pdms_cache_path:
            raise ValueError(
                f"loss={self.name!r} needs per-anchor PDM scores of the {a.num_anchors}-anchor vocabulary: set "
                "pdms_cache_path (agent.pdms_cache_path=DIR) or pass score_source"
            )
        return [
            TrajectoryTargetBuilder(int(a.num_poses), float(a.interval)),
            ScoreTargetBuilder(
                a.num_anchors,
                source=self.scores.source,
                pdms_cache_path=self.scores.pdms_cache_path,
                vocabulary_sha256=a.vocabulary_sha256,
                vocabulary_source=a.vocabulary_source,
            ),
        ]

    def human(self, targets: Dict[str, Tensor], device: torch.device) -> Tensor:
        """The human trajectory the loss anchors are compared with, (B, T_loss, 3) float32 on ``device``."""
        a = self.loss_anchors
        human = (
            targets["trajectory"] if a.on_2hz or "anchor_trajectory" not in targets else targets["anchor_trajectory"]
        )
        if human.shape[-2] != a.anchors.shape[1]:
            raise ValueError(
                f"compute_loss: human trajectory has {human.shape[-2]} poses, the loss anchors {a.anchors.shape[1]} "
                "(targets built for another vocabulary sampling?)"
            )
        return human.float().to(device)

    @staticmethod
    def score_targets(targets: Dict[str, Tensor], device: torch.device) -> Dict[str, Tensor]:
        """``{"nc", "dac", "ep", "ttc", "c"[, "ddc", "pdms"]}: (B, N)`` on ``device``."""
        # a v2 score source (scoring.metric_sets) gives score_pdms = EPDMS and no comfort C: the PDMS is enough
        missing = [] if "score_lk" in targets else [k for k in _REQUIRED_SCORES if f"score_{k}" not in targets]
        if missing:
            raise KeyError(
                f"compute_loss: targets lack per-anchor scores {['score_' + k for k in missing]}; set pdms_cache_path"
            )
        return {k: targets[f"score_{k}"].to(device) for k in _SCORE_KEYS if f"score_{k}" in targets}

    # ------------------------------------------------------------------------------ the objective
    def loss(self, features: Dict[str, Tensor], targets: Dict[str, Tensor], predictions: Dict[str, Tensor]) -> Tensor:
        raise NotImplementedError

    def predict(self, predictions: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """What the objective adds to (or changes in) the policy's outputs; default: nothing."""
        return predictions

    def modules(self) -> Dict[str, nn.Module]:
        """Modules the objective owns, by the name the agent registers them under (= state-dict prefix)."""
        return {}

    def frozen_modules(self) -> List[nn.Module]:
        """Owned modules the optimiser never updates and that stay in eval mode."""
        return []

    def training_callbacks(self, policy: nn.Module) -> List[Any]:
        return []

    # ----------------------------------------------------------------------- reference / RNG state
    @property
    def reference(self) -> Optional[nn.Module]:
        """The frozen reference policy (Safety DPO only)."""
        return None

    def refresh(self, policy: nn.Module) -> None:
        raise RuntimeError(f"loss={self.name!r} has no reference policy to refresh (only loss='dpo')")

    def rng_state(self) -> Optional[Tensor]:
        """State of the objective's own random generator (None: it has none)."""
        return None

    def set_rng_state(self, state: Optional[Tensor]) -> None:
        """Restore :meth:`rng_state` (ignored when the objective has no generator or ``state`` is None)."""


class DistillationObjective(Objective):
    """``loss: distill``: unified policy distillation KL(p_unified || pi) (paper stage 1)."""

    name = "distill"

    def __init__(self, config: DistillationConfig, scores: ScoreData):
        super().__init__(scores)
        self.config = config

    def loss(self, features, targets, predictions) -> Tensor:
        logits = predictions["logits"]
        loss = unified_distillation_loss(
            logits,
            self.anchors_on(logits.device),
            self.human(targets, logits.device),
            self.score_targets(targets, logits.device),
            self.config,
        )
        self.last_terms = {"distill/loss": float(loss.detach())}
        return loss


class SafetyDPOObjective(Objective):
    """``loss: dpo``: Safety DPO against ``reference``, a frozen copy of the policy owned here.

    The reference is copied from ``policy`` at construction and refreshed in place (:meth:`refresh`, so
    the module objects stay the same under DDP); the pair sampling uses a CPU generator seeded with
    ``seed`` (re-seeded when the vocabulary changes), whose state :meth:`rng_state` returns.
    """

    name = "dpo"
    #: the state-dict prefix of the reference (checkpoint format v1: ``reference_policy.*``)
    REFERENCE_NAME = "reference_policy"

    def __init__(self, policy: nn.Module, config: SafetyDPOConfig, scores: ScoreData, seed: Optional[int] = 0):
        super().__init__(scores)
        self.config = config
        self.seed = seed
        self._reference = copy.deepcopy(policy)
        self._reference.requires_grad_(False)
        self._reference.eval()
        self._loss: Optional[SafetyDPOLoss] = None
        self.last_pairs: Optional[Dict[str, list]] = None

    def set_anchors(self, anchors: LossAnchors) -> None:
        super().set_anchors(anchors)
        self._loss = SafetyDPOLoss(anchors.anchors, self.config, seed=self.seed)

    @property
    def generator(self) -> Optional[torch.Generator]:
        """The CPU generator of the pair sampling (None when ``seed`` is None)."""
        return self._loss.generator if self._loss is not None else None

    def rng_state(self) -> Optional[Tensor]:
        gen = self.generator
        return gen.get_state() if gen is not None else None

    def set_rng_state(self, state: Optional[Tensor]) -> None:
        gen = self.generator
        if gen is not None and state is not None:
            gen.set_state(state)

    @property
    def reference(self) -> nn.Module:
        return self._reference

    def refresh(self, policy: nn.Module) -> None:
        """pi_ref := pi_theta (in place)."""
        with torch.no_grad():
            self._reference.load_state_dict(policy.state_dict())
        self._reference.eval()

    def modules(self) -> Dict[str, nn.Module]:
        return {self.REFERENCE_NAME: self._reference}

    def frozen_modules(self) -> List[nn.Module]:
        return [self._reference]

    def loss(self, features, targets, predictions) -> Tensor:
        logits = predictions["logits"]
        with torch.no_grad():
            ref_logits = self._reference(features)["logits"]
        assert self._loss is not None, "set_anchors() was not called"
        result = self._loss(
            logits, ref_logits, self.human(targets, logits.device), self.score_targets(targets, logits.device)
        )
        self.last_terms = result.log_dict()
        # the preference pairs of this batch (anchor indices, -1 where masked) and their margins
        self.last_pairs = {
            "chosen": result.chosen.detach().cpu().tolist(),
            "rejected": result.rejected.detach().cpu().tolist(),
            "margin": result.margins.detach().cpu().tolist(),
        }
        return result.loss

    def training_callbacks(self, policy: nn.Module) -> List[Any]:
        """A Lightning callback refreshing the reference every ``reference_refresh_epochs`` epochs."""
        base = lightning_callback_base()
        if base is None:
            return []
        objective, every = self, int(self.config.reference_refresh_epochs)

        class ReferenceRefreshCallback(base):  # type: ignore[misc, valid-type]
            def on_train_epoch_end(self, trainer, pl_module) -> None:  # noqa: D401
                if (int(trainer.current_epoch) + 1) % every == 0:
                    objective.refresh(policy)

        return [ReferenceRefreshCallback()]


class ScoreLearningObjective(Objective):
    """``loss: score``: the score-learning baseline with its own :class:`ScoreHeads`.

    ``predict`` adds ``score_logit_<nc|dac|ep|ttc|c>`` (B, N) and replaces ``anchor_index`` by the argmax
    of the score-learning inference score; the policy logits are the imitation head.
    """

    name = "score"
    #: the state-dict prefix of the heads (checkpoint format v1: ``score_heads.*``)
    HEADS_NAME = "score_heads"

    def __init__(self, policy: nn.Module, config: ScoreLearningConfig, scores: ScoreData, hidden: int = 64):
        super().__init__(scores)
        self.config = config
        self.heads = ScoreHeads(int(policy.config.d_model), int(hidden))
        self._decoded: Optional[Tensor] = None
        policy.decoder.register_forward_hook(self._capture_decoded)

    def _capture_decoded(self, module, inputs, output) -> None:
        self._decoded = output

    def modules(self) -> Dict[str, nn.Module]:
        return {self.HEADS_NAME: self.heads}

    def predict(self, predictions: Dict[str, Tensor]) -> Dict[str, Tensor]:
        decoded, self._decoded = self._decoded, None
        if decoded is None:
            raise RuntimeError(
                "ScoreLearningObjective.predict: no decoder output captured (call it right after the policy)"
            )
        heads = self.heads(decoded)
        out = dict(predictions)
        for k, v in heads.items():
            out[f"score_logit_{k}"] = v
        out["anchor_index"] = score_learning_select({"imitation": out["logits"], **heads}, self.config)
        return out

    def loss(self, features, targets, predictions) -> Tensor:
        logits = predictions["logits"]
        heads = {"imitation": logits}
        for k in _REQUIRED_SCORES:
            key = f"score_logit_{k}"
            if key not in predictions:
                raise KeyError(f"compute_loss(loss='score'): predictions lack {key!r}; use this agent's forward()")
            heads[k] = predictions[key]
        result = score_learning_loss(
            heads,
            self.anchors_on(logits.device),
            self.human(targets, logits.device),
            self.score_targets(targets, logits.device),
            self.config,
        )
        self.last_terms = result.log_dict()
        return result.loss


def build_objective(
    loss: str,
    policy: nn.Module,
    *,
    distillation: DistillationConfig,
    safety_dpo: SafetyDPOConfig,
    score_learning: ScoreLearningConfig,
    scores: ScoreData,
    dpo_seed: Optional[int] = 0,
    score_head_hidden: int = 64,
) -> Objective:
    """The objective of the YAML ``loss:`` key (call :meth:`Objective.set_anchors` before use)."""
    if loss == "distill":
        return DistillationObjective(distillation, scores)
    if loss == "dpo":
        return SafetyDPOObjective(policy, safety_dpo, scores, seed=dpo_seed)
    if loss == "score":
        return ScoreLearningObjective(policy, score_learning, scores, hidden=score_head_hidden)
    raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
