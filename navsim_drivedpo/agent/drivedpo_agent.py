"""DriveDPO as a NAVSIM v1.1 agent (``navsim.agents.abstract_agent.AbstractAgent`` API).

Inside a NAVSIM checkout the class subclasses NAVSIM's ``AbstractAgent``; standalone it subclasses a
``torch.nn.Module`` stand-in with the same methods (:mod:`._navsim`).  One Hydra YAML
(``agent_configs/drivedpo_agent*.yaml``) serves NAVSIM's scripts and :func:`~.config_loading.agent_from_yaml`.

Call sequences (NAVSIM v1.1):

* training (``run_training.py``): ``__init__`` -> ``get_sensor_config`` -> ``get_feature_builders`` /
  ``get_target_builders`` (dataset / cache) -> per batch ``forward`` + ``compute_loss`` ->
  ``get_optimizers``; ``get_training_callbacks`` (DPO: reference refresh).  ``initialize`` is never
  called: weights to start from (e.g. the stage-1 policy for DPO) go in ``init_checkpoint_path``.
* scoring / submission (``run_pdm_score.py``, ``run_create_submission_pickle.py``): ``__init__`` ->
  ``initialize`` (loads ``checkpoint_path``) -> ``get_sensor_config`` -> per token ``compute_trajectory``.

Frames and units: anchors, targets and output trajectories are rear-axle poses (x [m], y [m],
heading [rad]) in the current ego frame (x forward, y left); pose k is at t = (k + 1) * interval.

Structure: the constructor groups its (YAML) arguments into :class:`~.settings.AgentSettings`, builds the
policy (:class:`~navsim_drivedpo.model.DriveDPOPolicy` over the vocabulary) and one objective
(:mod:`.objectives`, picked by ``loss``), and delegates ``compute_loss``, the target builders, the
training callbacks and the objective's extra outputs to it:
``"distill"`` = :class:`~.objectives.DistillationObjective` (paper stage 1); ``"dpo"`` =
:class:`~.objectives.SafetyDPOObjective` (owns the frozen reference policy, registered here as
``reference_policy``, and the pair-sampling generator); ``"score"`` =
:class:`~.objectives.ScoreLearningObjective` (owns the score heads, registered as ``score_heads``).
One scene's inference is :func:`~.inference.policy_outputs`.

Checkpoints: the state-dict keys are those of format v1 (``policy.*``, ``reference_policy.*``,
``score_heads.*``): the objectives' modules are registered on the agent under those names, so every
checkpoint written before the objectives existed loads unchanged.

Imitation distances (``imitation_poses``): ``"navsim"`` (default) compares the anchors' 2 Hz poses
(0.5 ... 4.0 s; poses 4, 9, ..., 39 of a 10 Hz vocabulary) with the 8-pose human target, the sampling
the loss weights were calibrated on; ``"anchors"`` compares all anchor poses with the human trajectory
interpolated to the anchor timestamps (``anchor_trajectory``).
"""

from __future__ import annotations

import logging
from typing import Any, ClassVar, Dict, List, Mapping, Optional

import numpy as np
import torch
from torch import Tensor

from ..anchors.resample import interpolation_matrix, resample_poses
from ..anchors.vocabulary import SAMPLINGS, hash_matches, interval_of, validate_vocabulary, vocabulary_hash
from ..common.errors import VocabularyMismatchError
from ..common.dataclasses import SensorConfig, Trajectory, TrajectorySampling
from ..model import DriveDPOModelConfig, DriveDPOPolicy
from ._navsim import AbstractAgent, init_abstract_agent, set_output_sampling
from .checkpoint import read_state_dict, save_agent_checkpoint
from .features import build_feature_builders
from .inference import policy_outputs
from .objectives import LOSSES, LossAnchors, Objective, SafetyDPOObjective, build_objective
from .protocol import InputKind
from .settings import AgentSettings, model_config_from

__all__ = ["DriveDPOAgent", "LOSSES", "model_config_from"]

logger = logging.getLogger(__name__)

_VOCAB_KEY = "policy.anchor_tokenizer.vocabulary"
_REF_PREFIX = SafetyDPOObjective.REFERENCE_NAME + "."


class DriveDPOAgent(AbstractAgent):
    """DriveDPO policy over a fixed anchor vocabulary, as a NAVSIM v1.1 agent (a :class:`~.protocol.SensorAgent`).

    Args (all keyword; YAML keys of ``agent_configs/drivedpo_agent*.yaml``, grouped by
    :class:`~.settings.AgentSettings`):

    model
        config: a ``DriveDPOModelConfig``, a dict of its fields with optional ``preset: light | default``,
        or a preset name; None = paper default.  ``num_anchors``, ``num_poses`` and ``pose_interval`` are
        taken from the vocabulary.
    vocabulary
        vocabulary_path: anchors ``.npy`` ((N, 40, 3) at 0.1 s or (N, 8, 3) at 0.5 s); None = the shipped
        default (the package's ``drivedpo_synthetic_256.npy``, or ``$DRIVEDPO_VOCABULARY``); relative paths are
        relative to the working directory.  vocabulary: an (N, T, 3) array
        instead.  use_checkpoint_vocabulary: when a loaded checkpoint carries another vocabulary, adopt
        it (True) or refuse the checkpoint (False, default: ``VocabularyMismatchError`` naming both
        vocabulary hashes and files).
    checkpoints
        checkpoint_path: weights loaded by :meth:`initialize` (scoring / submission); None = none.
        init_checkpoint_path: weights loaded in the constructor (training start; the DPO reference is
        the loaded policy).
    inputs
        missing_camera: ``"zeros"`` | ``"omit"`` | ``"error"`` for missing camera images.
        trajectory_sampling: output sampling of ``forward``'s ``trajectory`` and of
        :meth:`compute_trajectory` (dict ``{time_horizon, interval_length}`` or a TrajectorySampling);
        None = the anchors' own (e.g. 40 poses at 0.1 s).  Other samplings are linear resamplings
        (heading unwrapped) of the selected anchor and must not reach past 4 s.
    objective (:mod:`.objectives`)
        loss: ``"distill"`` | ``"dpo"`` | ``"score"``.  distillation: ``DistillationConfig`` fields.
        safety_dpo: ``SafetyDPOConfig`` fields (its ``distillation`` defaults to ``distillation``).
        score_learning: ``ScoreLearningConfig`` fields.  score_head_hidden: width of the score heads.
        dpo_seed: seed of the DPO sampling generator.  imitation_poses: ``"navsim"`` | ``"anchors"``.
        pdms_cache_path: per-anchor PDM score cache (``navsim_drivedpo.caches.PDMSCache``) for the
        training targets, opened lazily; score_source: an in-memory score source (``.get(token)``) instead.
    optimizer
        lr, weight_decay: AdamW.
    """

    requires_scene = False  # NAVSIM's flag
    input_kind: ClassVar[InputKind] = "agent_input"

    def __init__(
        self,
        config: Any = None,
        *,
        vocabulary_path: Optional[str] = None,
        vocabulary: Any = None,
        use_checkpoint_vocabulary: bool = False,
        checkpoint_path: Optional[str] = None,
        init_checkpoint_path: Optional[str] = None,
        missing_camera: str = "zeros",
        trajectory_sampling: Any = None,
        loss: str = "distill",
        distillation: Optional[Mapping[str, Any]] = None,
        safety_dpo: Optional[Mapping[str, Any]] = None,
        score_learning: Optional[Mapping[str, Any]] = None,
        score_head_hidden: int = 64,
        dpo_seed: Optional[int] = 0,
        imitation_poses: str = "navsim",
        pdms_cache_path: Optional[str] = None,
        score_source: Any = None,
        lr: float = 1e-4,
        weight_decay: float = 0.0,
    ):
        init_abstract_agent(self)  # NAVSIM v1.1's or v2's AbstractAgent constructor (v2 takes trajectory_sampling)
        self.requires_scene = False
        # 1. settings (grouped, validated), 2. policy over the vocabulary, 3. the objective of `loss`
        self.settings = settings = AgentSettings.from_arguments(
            config=config,
            vocabulary_path=vocabulary_path,
            vocabulary=vocabulary,
            use_checkpoint_vocabulary=use_checkpoint_vocabulary,
            checkpoint_path=checkpoint_path,
            init_checkpoint_path=init_checkpoint_path,
            missing_camera=missing_camera,
            trajectory_sampling=trajectory_sampling,
            loss=loss,
            distillation=distillation,
            safety_dpo=safety_dpo,
            score_learning=score_learning,
            score_head_hidden=score_head_hidden,
            dpo_seed=dpo_seed,
            imitation_poses=imitation_poses,
            pdms_cache_path=pdms_cache_path,
            score_source=score_source,
            lr=lr,
            weight_decay=weight_decay,
        )
        vocab, self.vocabulary_path = settings.vocabulary.load()
        self._vocabulary_source = self.vocabulary_path or "(vocabulary array)"
        self._build_policy(vocab)
        self._build_objective()
        self._install_vocabulary(vocab)
        if settings.checkpoints.init_path:
            self.load_checkpoint(settings.checkpoints.init_path, _with_reference=False)

    def _build_policy(self, vocab: np.ndarray) -> None:
        n, t = vocab.shape[:2]
        self.model_config = self.settings.model.replace(
            num_anchors=int(n), num_poses=int(t), pose_interval=SAMPLINGS[t]
        )
        self.policy = DriveDPOPolicy(self.model_config, vocab.astype(np.float32))
        self._feature_builders = build_feature_builders(self.model_config, self.settings.inputs.missing_camera)

    def _build_objective(self) -> None:
        s = self.settings.objective
        self.objective: Objective = build_objective(
            s.loss,
            self.policy,
            distillation=s.distillation,
            safety_dpo=s.safety_dpo,
            score_learning=s.score_learning,
            scores=s.scores,
            dpo_seed=s.dpo_seed,
            score_head_hidden=s.score_head_hidden,
        )
        for name, module in self.objective.modules().items():  # the checkpoint names: reference_policy, score_heads
            self.add_module(name, module)

    # ------------------------------------------------------------------ settings (read-only views)
    # Every setting is read from ``self.settings`` (:class:`~.settings.AgentSettings`; NAVSIM needs only the
    # constructor arguments). These three remain because code outside the agent reads them off any trained
    # agent: the loss name (checkpoints, the Hydra tests), the distillation and Safety DPO configs (the pair
    # diagnostics and the ablation's pair statistics).
    @property
    def loss_name(self) -> str:
        return self.settings.objective.loss

    @property
    def distillation_config(self):
        return self.settings.objective.distillation

    @property
    def safety_dpo_config(self):
        return self.settings.objective.safety_dpo

    @property
    def last_loss_terms(self) -> Dict[str, float]:
        """The parts of the last :meth:`compute_loss` (``"distill/loss"``, ``"dpo/..."``, ...)."""
        return self.objective.last_terms

    @property
    def last_dpo_pairs(self) -> Optional[Dict[str, list]]:
        """DPO: the preference pairs of the last batch (``chosen`` / ``rejected`` anchor indices, ``margin``)."""
        return getattr(self.objective, "last_pairs", None)

    # ------------------------------------------------------------------------------------ vocabulary
    def _install_vocabulary(self, vocab: np.ndarray) -> None:
        """Set the (N, T, 3) float64 vocabulary and everything derived from it (output poses, loss anchors)."""
        vocab = validate_vocabulary(vocab)
        if vocab.shape[1] != self.policy.num_poses:
            raise ValueError(
                f"vocabulary has {vocab.shape[1]} poses per anchor, the policy was built for {self.policy.num_poses}"
            )
        self._vocabulary = vocab
        self.vocabulary_sha256 = vocabulary_hash(vocab)  # THE vocabulary identity (cache headers use it too)
        n, t = vocab.shape[:2]
        dt = interval_of(vocab)
        self.anchor_sampling = TrajectorySampling(num_poses=int(t), interval_length=dt)
        out = self.settings.inputs.trajectory_sampling or self.anchor_sampling
        self.output_sampling = out
        set_output_sampling(self, out)
        same = int(out.num_poses) == t and abs(float(out.interval_length) - dt) < 1e-9
        if same:
            out_np = vocab.copy()
        else:
            W = interpolation_matrix(t, dt, int(out.num_poses), float(out.interval_length))
            out_np = resample_poses(vocab, dt, int(out.num_poses), float(out.interval_length), wrap=True, W=W)
        self._output_vocab_np = out_np
        device = self.policy.vocabulary.device
        vocab32 = torch.from_numpy(vocab.astype(np.float32))
        for policy in (self.policy, self.objective.reference):
            if policy is not None and not torch.equal(policy.vocabulary.cpu(), vocab32):
                policy.set_vocabulary(vocab.astype(np.float32))
        self.register_buffer("_output_vocab", torch.from_numpy(out_np.astype(np.float32)).to(device), persistent=False)
        # anchors the losses compare with the human trajectory
        on_2hz = self.settings.objective.imitation_poses == "navsim" and t in SAMPLINGS
        loss_anchors = (vocab[:, 4::5] if t == 40 else vocab) if on_2hz else vocab
        self.objective.set_anchors(
            LossAnchors(
                torch.from_numpy(np.ascontiguousarray(loss_anchors, np.float32)),
                on_2hz,
                int(t),
                dt,
                self.vocabulary_sha256,
                self._vocabulary_source,
            )
        )

    @property
    def vocabulary(self) -> np.ndarray:
        """The (N, T, 3) float64 anchor vocabulary."""
        return self._vocabulary

    @property
    def num_anchors(self) -> int:
        return int(self._vocabulary.shape[0])

    # --------------------------------------------------------------------------- NAVSIM agent API
    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self) -> None:
        """Load ``checkpoint_path`` (our format, or NAVSIM / Lightning with ``agent.``-prefixed keys)."""
        path = self.settings.checkpoints.path
        if path is None:
            logger.info(
                "DriveDPOAgent.initialize: checkpoint_path is None, no weights loaded (the policy keeps its initial "
                "weights)"
            )
            return
        self.load_checkpoint(path)
        logger.info("DriveDPOAgent.initialize: loaded %s", path)

    def get_sensor_config(self):
        """Current frame (index 3) only: LiDAR, plus cam_l0 / cam_f0 / cam_r0 when the model uses the camera."""
        cur = [3]
        cams = cur if self.model_config.use_camera else False
        return SensorConfig(
            cam_f0=cams,
            cam_l0=cams,
            cam_l1=False,
            cam_l2=False,
            cam_r0=cams,
            cam_r1=False,
            cam_r2=False,
            cam_b0=False,
            lidar_pc=cur,
        )

    def get_feature_builders(self) -> List[Any]:
        return list(self._feature_builders)

    def get_target_builders(self) -> List[Any]:
        """The objective's target builders (human trajectory + per-anchor scores)."""
        return self.objective.target_builders()

    def forward(self, features: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """Batched features -> ``logits`` / ``log_probs`` / ``probs`` (B, N), ``anchor_index`` (B,) int64 and
        ``trajectory`` (B, T_out, 3) = the selected anchor at ``output_sampling``; with ``loss="score"``
        also ``score_logit_<nc|dac|ep|ttc|c>`` (B, N) and the selection by the score-learning score."""
        out = self.objective.predict(dict(self.policy(features)))
        out["trajectory"] = self._output_vocab[out["anchor_index"]]
        return out

    def compute_loss(
        self, features: Dict[str, Tensor], targets: Dict[str, Tensor], predictions: Dict[str, Tensor]
    ) -> Tensor:
        """One scalar tensor: the objective's loss (its components in ``last_loss_terms``)."""
        return self.objective.loss(features, targets, predictions)

    # --------------------------------------------------------------------------------- inference
    def trajectory_of(self, anchor_index: int) -> Any:
        """Anchor ``anchor_index`` as a ``Trajectory`` at ``output_sampling`` (float64 poses equal to the
        vocabulary entry, or its resampling when ``trajectory_sampling`` differs)."""
        return Trajectory(self._output_vocab_np[int(anchor_index)].copy(), self.output_sampling)

    def compute_trajectory(self, agent_input) -> Any:
        """The selected anchor for one AgentInput (:func:`~.inference.policy_outputs`); leaves the agent in
        eval mode, as NAVSIM's default does."""
        self.eval()
        return policy_outputs(self, agent_input).trajectory

    @property
    def device(self) -> torch.device:
        return self._output_vocab.device

    # ------------------------------------------------------------------------------ optimisation
    def trainable_parameters(self) -> List[torch.nn.Parameter]:
        """Parameters the optimiser updates (never the objective's frozen modules, e.g. the DPO reference)."""
        frozen = {id(p) for m in self.objective.frozen_modules() for p in m.parameters()}
        return [p for p in self.parameters() if p.requires_grad and id(p) not in frozen]

    def get_optimizers(self):
        opt = self.settings.optimizer
        return torch.optim.AdamW(self.trainable_parameters(), lr=opt.lr, weight_decay=opt.weight_decay)

    def get_training_callbacks(self) -> List[Any]:
        """The objective's callbacks (DPO: refresh the reference every ``reference_refresh_epochs`` epochs)."""
        return self.objective.training_callbacks(self.policy)

    def refresh_reference(self) -> None:
        """pi_ref := pi_theta (``loss="dpo"`` only): copy the policy weights into the objective's frozen
        reference, in place, so the module objects stay the same under DDP."""
        self.objective.refresh(self.policy)

    def train(self, mode: bool = True):
        super().train(mode)
        for module in self.objective.frozen_modules() if hasattr(self, "objective") else ():
            module.eval()
        return self

    # ------------------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, path: str) -> None:
        """Write our checkpoint format (state dict, model config, vocabulary hash, loss)."""
        save_agent_checkpoint(
            path,
            self.state_dict(),
            config=self.model_config.to_dict(),
            vocabulary_sha256=self.vocabulary_sha256,
            loss=self.loss_name,
            num_anchors=self.num_anchors,
        )

    def load_checkpoint(self, path: str, _with_reference: bool = True) -> Dict[str, Any]:
        """Load weights from our format or a NAVSIM / Lightning checkpoint; returns its metadata.

        A checkpoint of another vocabulary (its vocabulary buffer, or else its recorded ``vocabulary_sha256``;
        the pre-``vocabulary_hash`` float32 value is accepted too) raises :class:`VocabularyMismatchError`
        naming both hashes and files, unless ``use_checkpoint_vocabulary`` (then its vocabulary replaces the
        configured one); ``reference_policy.*`` entries are optional (a DPO checkpoint loads
        into any agent; into a DPO agent without them, or with ``_with_reference=False``, the reference
        becomes a copy of the loaded policy).  Everything else must match exactly.
        """
        sd, meta = read_state_dict(path)
        ck_vocab = sd.pop(_VOCAB_KEY, None)
        sd.pop(_REF_PREFIX + "anchor_tokenizer.vocabulary", None)
        if ck_vocab is not None:
            same = tuple(ck_vocab.shape) == tuple(self._vocabulary.shape) and torch.equal(
                ck_vocab.float(), torch.from_numpy(self._vocabulary.astype(np.float32))
            )
            if not same:
                if self.settings.vocabulary.adopt_from_checkpoint:
                    self._vocabulary_source = f"checkpoint {path}"
                    self._install_vocabulary(ck_vocab.double().numpy())
                    self._feature_builders = build_feature_builders(
                        self.model_config, self.settings.inputs.missing_camera
                    )
                elif ck_vocab.ndim != 3 or ck_vocab.shape[1] != self.policy.num_poses:
                    raise ValueError(
                        f"{path}: trained with {tuple(ck_vocab.shape)} anchors, incompatible with the configured "
                        f"vocabulary {self._vocabulary.shape} (poses per anchor differ)"
                    )
                else:
                    ck_hash = str(meta.get("vocabulary_sha256") or vocabulary_hash(ck_vocab.double().numpy()))
                    raise VocabularyMismatchError(
                        self.vocabulary_sha256,
                        f"the configured vocabulary {self._vocabulary_source} {self._vocabulary.shape}",
                        ck_hash,
                        f"checkpoint {path} {tuple(ck_vocab.shape)}",
                        f"{path}: trained with another anchor vocabulary (use_checkpoint_vocabulary=true adopts it)",
                    )
        elif meta.get("vocabulary_sha256") and not hash_matches(str(meta["vocabulary_sha256"]), self._vocabulary):
            raise VocabularyMismatchError(
                self.vocabulary_sha256,
                f"the configured vocabulary {self._vocabulary_source} {self._vocabulary.shape}",
                str(meta["vocabulary_sha256"]),
                f"checkpoint {path} (recorded vocabulary_sha256; no vocabulary buffer)",
                f"{path}: trained with another anchor vocabulary",
            )
        has_ref = any(k.startswith(_REF_PREFIX) for k in sd)
        reference = self.objective.reference
        load_reference = reference is not None and has_ref and _with_reference
        if not load_reference:
            sd = {k: v for k, v in sd.items() if not k.startswith(_REF_PREFIX)}
        try:
            missing, unexpected = self.load_state_dict(sd, strict=False)
        except RuntimeError as e:
            raise ValueError(
                f"{path}: weights do not fit this agent's model config ({e}); checkpoint config: {meta.get('config')}"
            ) from None
        missing = [k for k in missing if k != _VOCAB_KEY and not k.startswith(_REF_PREFIX)]
        if missing or unexpected:
            raise ValueError(
                f"{path}: state dict does not match DriveDPOAgent(loss={self.loss_name!r}): "
                f"missing {missing[:6]}{' ...' if len(missing) > 6 else ''}, unexpected "
                f"{unexpected[:6]}{' ...' if len(unexpected) > 6 else ''}"
            )
        if reference is not None and not load_reference:
            self.refresh_reference()
        return meta

    @classmethod
    def from_checkpoint(cls, path: str, **kwargs: Any) -> "DriveDPOAgent":
        """An agent rebuilt from one of our checkpoints (its config and vocabulary), weights loaded."""
        sd, meta = read_state_dict(path)
        if "config" not in meta or _VOCAB_KEY not in sd:
            raise ValueError(
                f"{path}: not a drivedpo-agent checkpoint with config and vocabulary; construct the agent and call "
                "load_checkpoint"
            )
        cfg = {k: v for k, v in meta["config"].items() if k not in ("num_anchors", "num_poses", "pose_interval")}
        kwargs.setdefault("loss", meta.get("loss", "distill"))
        agent = cls(config=DriveDPOModelConfig(**cfg), vocabulary=sd[_VOCAB_KEY].double().numpy(), **kwargs)
        agent.load_checkpoint(path)
        return agent

    def parameter_count(self) -> int:
        """Trainable parameters (policy + score heads; the reference is frozen)."""
        return sum(p.numel() for p in self.trainable_parameters())
