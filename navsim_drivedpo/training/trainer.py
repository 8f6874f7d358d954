"""Plain-PyTorch trainer: unified policy distillation (stage 1) then Safety DPO (stage 2).

``drivedpo train --config FILE [--stage distill|dpo] [--resume]`` reads a YAML :class:`TrainConfig`.
Every stage writes into ``out/<stage>/``:

* ``state_epoch<k>.pt`` / ``state_last.pt``: the full training state after epoch k (agent weights incl. the
  DPO reference policy, optimizer, scheduler, RNG states of torch / numpy / python and of the DPO
  sampler, epoch and step counters, the config, ``vocabulary_sha256``), written atomically (temp file +
  ``os.replace``) and read back with ``torch.load(weights_only=True)``. ``--resume`` restarts after the last
  complete epoch and reproduces the uninterrupted run (data order is a pure function of seed and epoch); a
  state of another vocabulary is refused.  At stage start the PDMS cache's header hash must equal the agent's
  vocabulary hash (``VocabularyMismatchError`` otherwise).
* ``policy.pt``: the final agent checkpoint (``DriveDPOAgent.from_checkpoint`` / ``checkpoint_path``).
* ``metrics.jsonl``: one line per step with every loss part (distill loss; DPO loss, KL, distillation
  auxiliary, reward margin, preference accuracy, pairs and masked pairs) and one per epoch.
* ``dpo_pairs.jsonl`` (DPO stage): per step the batch's tokens with the chosen and rejected anchor indices
  (-1 where a sample had no eligible rejected anchor) and each pair's reward margin.
* held-out DPO diagnostics (DPO stage, ``heldout_split``, default ``val``): a FIXED set of preference pairs
  built once, at stage start, from the held-out scenes with the training rules (K samples of the stage-start
  policy, chosen = max p_unified, rejected by the configured strategy).  At step 0 and at every epoch end a
  ``"heldout": true`` line in ``metrics.jsonl`` gives, in eval mode, ``heldout_pref_acc`` / ``heldout_margin``
  (implicit reward margin against the frozen *stage-start* policy: "has DPO moved the policy"),
  ``heldout_logp_chosen`` / ``heldout_logp_rejected`` (mean log pi_theta), ``heldout_dlogp_*`` (change since
  stage start), ``heldout_logp_acc`` (share of pairs with log pi(c) > log pi(r)) and ``heldout_ref_pref_acc`` /
  ``heldout_ref_margin`` (against the current pi_ref, before its refresh; 0 right after a refresh by
  construction).

The DPO stage starts from the distillation policy (``dpo.init_from``, default the stage-1 ``policy.pt``);
the frozen reference pi_ref is refreshed from the current policy every ``reference_refresh_epochs``.
"""

from __future__ import annotations

import json
import os
import random
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np
import torch

from ..agent.config_loading import shipped_agent_yaml
from ..common.atomic import atomic_write_text, atomic_write_with, remove_temp_files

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


# --------------------------------------------------------------------------------------------- data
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


def _batches(n: int, batch_size: int, seed: int, epoch: int) -> List[np.ndarray]:
    order = np.random.default_rng([seed, epoch, 17]).permutation(n)
    return [order[i : i + batch_size] for i in range(0, n, batch_size)]


def _collate(ds: SceneDataset, idx: np.ndarray):
    feats = {k: _expand(torch.stack([ds.items[i][0][k] for i in idx])) for k in ds.items[idx[0]][0]}
    targs = {k: torch.stack([ds.items[i][1][k] for i in idx]) for k in ds.items[idx[0]][1]}
    return feats, targs


# ------------------------------------------------------------------------------------- checkpoints
def _atomic_torch_save(obj: Any, path: str) -> None:
    atomic_write_with(path, lambda fh: torch.save(obj, fh))


def _rng_state(agent) -> Dict[str, Any]:
    objective = getattr(agent, "objective", None)  # agent.objectives.Objective: its own generator (DPO), else None
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": json.dumps([name, keys.tolist(), int(pos), int(has_gauss), float(gauss)]),
        "python": json.dumps(random.getstate()[1]),
        "dpo_generator": objective.rng_state() if objective is not None else None,
    }


def _set_rng_state(agent, st: Dict[str, Any]) -> None:
    torch.set_rng_state(st["torch"])
    name, keys, pos, has_gauss, gauss = json.loads(st["numpy"])
    np.random.set_state((name, np.array(keys, dtype=np.uint32), pos, has_gauss, gauss))
    random.setstate((3, tuple(json.loads(st["python"])), None))
    objective = getattr(agent, "objective", None)
    if objective is not None:
        objective.set_rng_state(st.get("dpo_generator"))


class MetricsLog:
    """Append-only JSONL log; on resume, lines past the restored step are dropped (a killed epoch)."""

    def __init__(self, path: str, keep_until_step: Optional[int] = None):
        self.path = path
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if keep_until_step is not None and os.path.exists(path):
            kept = []
            with open(path) as fh:
                for line in fh:
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError:
                        break  # torn last line of a killed run
                    if rec.get("step", -1) <= keep_until_step:
                        kept.append(line if line.endswith("\n") else line + "\n")
            atomic_write_text(path, "".join(kept))
        elif keep_until_step is None and os.path.exists(path):
            os.unlink(path)

    def write(self, rec: Dict[str, Any]) -> None:
        with open(self.path, "a") as fh:
            fh.write(json.dumps(rec) + "\n")


# ------------------------------------------------------------------------------- held-out DPO diagnostics
def _set_batchnorm_eval(module: torch.nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()


class HeldoutPairs:
    """A fixed set of DPO preference pairs on held-out scenes, built once from the stage-start policy.

    Pairs use the training rules (``safety_dpo_loss``'s sampling of K anchors from the policy -- here the
    stage-start policy with its own seeded generator -- chosen = max p_unified among them, rejected by the
    configured strategy); the stage-start log-probabilities of both members are kept, so :meth:`evaluate`
    can measure how far DPO has moved the policy, independent of the reference refreshes.
    """

    def __init__(self, agent, dataset: SceneDataset, batch_size: int, seed: int):
        from ..losses.safety_dpo import safety_dpo_loss

        self.dataset = dataset
        self.beta = float(agent.safety_dpo_config.beta)
        n = len(dataset)
        self.batches = [np.arange(i, min(i + batch_size, n)) for i in range(0, n, batch_size)]
        gen = torch.Generator().manual_seed(int(seed) * 7919 + 104729)
        chosen, rejected, valid, start_c, start_r = [], [], [], [], []
        was_training = agent.training
        agent.eval()
        with torch.no_grad():
            for idx in self.batches:
                feats, targs = _collate(dataset, idx)
                logits = agent(feats)["logits"]
                human = agent._human(targs).to(logits.device)
                scores = {k: v.to(logits.device) for k, v in agent._scores(targs).items()}
                res = safety_dpo_loss(
                    logits, logits, agent._loss_anchors, human, scores, agent.safety_dpo_config, generator=gen
                )
                c, r = res.chosen.clamp_min(0), res.rejected.clamp_min(0)
                log_pi = torch.log_softmax(logits.double(), dim=-1)
                chosen.append(c)
                rejected.append(r)
                valid.append(res.valid)
                start_c.append(log_pi.gather(1, c[:, None])[:, 0])
                start_r.append(log_pi.gather(1, r[:, None])[:, 0])
        agent.train(was_training)
        self.chosen, self.rejected, self.valid = torch.cat(chosen), torch.cat(rejected), torch.cat(valid)
        self.start_chosen, self.start_rejected = torch.cat(start_c), torch.cat(start_r)

    @property
    def num_pairs(self) -> int:
        return int(self.valid.sum())

    def evaluate(self, agent) -> Dict[str, float]:
        """``heldout_*`` (vs the stage-start policy) and ``heldout_ref_*`` (vs the current pi_ref), eval mode."""
        from ..losses.safety_dpo import preference_diagnostics

        pol_c, pol_r, ref_c, ref_r = [], [], [], []
        was_training = agent.training
        agent.eval()
        ref = getattr(agent, "reference_policy", None)
        with torch.no_grad():
            for bi, idx in enumerate(self.batches):
                feats, _ = _collate(self.dataset, idx)
                sl = slice(int(idx[0]), int(idx[-1]) + 1)
                c, r = self.chosen[sl, None], self.rejected[sl, None]
                lp = torch.log_softmax(agent(feats)["logits"].double(), dim=-1)
                pol_c.append(lp.gather(1, c)[:, 0])
                pol_r.append(lp.gather(1, r)[:, 0])
                if ref is not None:
                    lr = torch.log_softmax(ref(feats)["logits"].double(), dim=-1)
                    ref_c.append(lr.gather(1, c)[:, 0])
                    ref_r.append(lr.gather(1, r)[:, 0])
        agent.train(was_training)
        pc, pr = torch.cat(pol_c), torch.cat(pol_r)
        out = preference_diagnostics(
            pc, pr, self.start_chosen, self.start_rejected, beta=self.beta, valid=self.valid, prefix="heldout_"
        )
        if ref_c:
            d = preference_diagnostics(
                pc, pr, torch.cat(ref_c), torch.cat(ref_r), beta=self.beta, valid=self.valid, prefix="heldout_ref_"
            )
            out.update({k: d[k] for k in ("heldout_ref_pref_acc", "heldout_ref_margin")})
        return out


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


# ---------------------------------------------------------------------------------------- training
def build_agent(cfg: TrainConfig, stage: str, init_from: Optional[str]):
    from ..agent.config_loading import agent_from_yaml

    overrides = dict(cfg.agent_overrides)
    overrides.update({"loss": stage, "pdms_cache_path": cfg.pdms_cache, "checkpoint_path": None})
    if init_from:
        overrides["init_checkpoint_path"] = init_from
    overrides.setdefault("dpo_seed", cfg.seed)
    return agent_from_yaml(cfg.agent, **overrides)


def _scheduler(opt, st: StageConfig, total_steps: int):
    if st.scheduler == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, total_steps))
    if st.scheduler == "constant":
        return torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)
    raise ValueError(f"scheduler: unknown '{st.scheduler}' (constant | cosine)")


def _load_resume_state(out: str, last: str):
    """``(state, path)`` to resume from: ``state_last.pt``, or -- when that file is damaged (truncated, zeroed,
    not a torch file) -- the newest ``state_epochNNN.pt`` beside it that loads (the trainer keeps the last two).
    Raises ``ValueError`` naming every file tried when none loads."""
    candidates = [last] + sorted(
        (os.path.join(out, f) for f in os.listdir(out) if f.startswith("state_epoch") and f.endswith(".pt")),
        reverse=True,
    )
    problems = []
    for path in candidates:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # zipfile / unpickling / EOF errors of a damaged file: try the next one
            problems.append(f"{path}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
            continue
        if not isinstance(state, dict) or "epoch" not in state or "agent" not in state:
            problems.append(f"{path}: not a training state (no 'epoch' / 'agent')")
            continue
        if problems:
            print(f"[train] resume: {'; '.join(problems)}; resuming from {path} (epoch {int(state['epoch']) + 1})")
        return state, path
    raise ValueError("resume: no training state loads (pass --force to train afresh): " + "; ".join(problems))


def train_stage(
    cfg: TrainConfig,
    stage: str,
    resume: bool = False,
    dataset: Optional[SceneDataset] = None,
    stop_after_steps: Optional[int] = None,
    loss_override: Optional[str] = None,
    heldout_dataset: Optional[SceneDataset] = None,
) -> str:
    """Run one stage; returns the path of its final ``policy.pt``. ``stop_after_steps`` (tests) stops
    mid-epoch without writing, like a kill. ``loss_override="score"`` trains the score-learning baseline
    with the distillation stage's schedule (output folder ``score``). ``heldout_dataset`` (DPO stage): the
    scenes of the held-out diagnostics (default: built from ``cfg.heldout_split``)."""
    from tqdm import tqdm

    if stage not in STAGES:
        raise ValueError(f"--stage: unknown '{stage}' (distill | dpo)")
    st: StageConfig = getattr(cfg, stage)
    loss_name = loss_override or stage
    out = os.path.join(cfg.out, loss_name)
    os.makedirs(out, exist_ok=True)
    remove_temp_files(out)  # of a checkpoint save interrupted by a kill: never completed, never read
    init_from = st.init_from
    if stage == "dpo" and init_from is not None and not str(init_from).strip():
        raise ValueError(
            "dpo.init_from: empty checkpoint path (the DPO stage starts from a trained policy; "
            f"null = {cfg.out}/distill/policy.pt)"
        )
    if stage == "dpo" and init_from is None:
        init_from = os.path.join(cfg.out, "distill", "policy.pt")
        if not os.path.exists(init_from):
            raise ValueError(
                f"dpo stage starts from the distillation policy {init_from}: run --stage distill first or set "
                "dpo.init_from"
            )
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    agent = build_agent(cfg, loss_name, init_from)
    if os.path.isfile(os.path.join(cfg.pdms_cache, "header.json")):  # scores of THIS vocabulary, or stop here
        from ..caches.format import check_cache_vocabulary

        check_cache_vocabulary(
            cfg.pdms_cache,
            agent.vocabulary_sha256,
            agent.vocabulary_path or "(agent vocabulary array)",
            f"train {loss_name}: pdms_cache was built for another anchor vocabulary than the agent's",
        )
    if dataset is None:
        files = select_scene_files(cfg.scenes, cfg.train_split, cfg.max_scenes)
        _check_cache_scenes(cfg, files)
        dataset = SceneDataset(files, agent.get_feature_builders(), agent.get_target_builders(), progress=cfg.progress)
    heldout = None
    if loss_name == "dpo":
        if heldout_dataset is None:
            heldout_dataset = build_heldout_dataset(cfg, agent)
        if heldout_dataset is not None and len(heldout_dataset):
            heldout = HeldoutPairs(agent, heldout_dataset, cfg.batch_size, cfg.seed)  # from the stage-start policy
    freeze_bn = st.freeze_batchnorm if st.freeze_batchnorm is not None else stage == "dpo"
    batches_per_epoch = len(_batches(len(dataset), cfg.batch_size, cfg.seed, 0))
    opt = torch.optim.AdamW(agent.trainable_parameters(), lr=st.lr, weight_decay=st.weight_decay)
    sched = _scheduler(opt, st, st.epochs * batches_per_epoch)
    start_epoch, step = 0, 0
    last = os.path.join(out, "state_last.pt")
    if resume and os.path.exists(last):
        state, last = _load_resume_state(out, last)
        if state.get("stage") != loss_name:
            raise ValueError(f"{last}: is a '{state.get('stage')}' state, not '{loss_name}'")
        if state.get("vocabulary_sha256") and state["vocabulary_sha256"] != agent.vocabulary_sha256:
            from ..common.errors import VocabularyMismatchError

            raise VocabularyMismatchError(
                agent.vocabulary_sha256,
                f"the agent's vocabulary {agent.vocabulary_path}",
                state["vocabulary_sha256"],
                f"training state {last}",
                "resume",
            )
        agent.load_state_dict(state["agent"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        _set_rng_state(agent, state["rng"])
        start_epoch, step = int(state["epoch"]) + 1, int(state["step"])
        log = MetricsLog(os.path.join(out, "metrics.jsonl"), keep_until_step=step)
        pair_log = MetricsLog(os.path.join(out, "dpo_pairs.jsonl"), keep_until_step=step)
    else:
        log = MetricsLog(os.path.join(out, "metrics.jsonl"))
        pair_log = MetricsLog(os.path.join(out, "dpo_pairs.jsonl"))
    every = int(agent.safety_dpo_config.reference_refresh_epochs) if stage == "dpo" else 0
    if heldout is not None and start_epoch == 0:
        log.write({"stage": loss_name, "epoch": -1, "step": step, "heldout": True, **heldout.evaluate(agent)})
    for epoch in range(start_epoch, st.epochs):
        agent.train()
        if freeze_bn:
            _set_batchnorm_eval(agent.policy)
        sums: Dict[str, float] = {}
        t0 = time.perf_counter()
        bar = tqdm(
            _batches(len(dataset), cfg.batch_size, cfg.seed, epoch),
            desc=f"{stage} epoch {epoch + 1}/{st.epochs}",
            unit="batch",
            disable=not cfg.progress,
            leave=False,
        )
        for idx in bar:
            feats, targs = _collate(dataset, idx)
            pred = agent(feats)
            loss = agent.compute_loss(feats, targs, pred)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"{stage} epoch {epoch} step {step}: non-finite loss {float(loss)}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            terms = dict(agent.last_loss_terms)
            rec = {
                "stage": loss_name,
                "epoch": epoch,
                "step": step,
                "lr": opt.param_groups[0]["lr"],
                "loss": float(loss.detach()),
                **terms,
            }
            log.write(rec)
            pairs = getattr(agent, "last_dpo_pairs", None) if loss_name == "dpo" else None
            if pairs is not None:  # inspectable DPO pairs: token, chosen / rejected anchor, margin
                pair_log.write({"step": step, "tokens": [dataset.tokens[i] for i in idx], **pairs})
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
            if stop_after_steps is not None and step >= stop_after_steps:
                return ""
        n = max(1, len(dataset) // cfg.batch_size + (len(dataset) % cfg.batch_size > 0))
        log.write(
            {
                "stage": loss_name,
                "epoch": epoch,
                "step": step,
                "epoch_end": True,
                "seconds": time.perf_counter() - t0,
                **{f"mean/{k}": v / n for k, v in sums.items()},
            }
        )
        if heldout is not None:  # before the refresh: heldout_ref_* is against this epoch's pi_ref
            log.write({"stage": loss_name, "epoch": epoch, "step": step, "heldout": True, **heldout.evaluate(agent)})
        if every and (epoch + 1) % every == 0:
            agent.refresh_reference()
        state = {
            "stage": loss_name,
            "epoch": epoch,
            "step": step,
            "vocabulary_sha256": agent.vocabulary_sha256,
            "agent": agent.state_dict(),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "rng": _rng_state(agent),
            "config": _plain(asdict(cfg)),
        }
        _atomic_torch_save(state, os.path.join(out, f"state_epoch{epoch + 1:03d}.pt"))
        _atomic_torch_save(state, last)
        if epoch >= 1:  # keep the last two epoch states
            old = os.path.join(out, f"state_epoch{epoch - 1:03d}.pt")
            if os.path.exists(old):
                os.unlink(old)
    policy = os.path.join(out, "policy.pt")
    agent.save_checkpoint(policy)  # atomic (agent.checkpoint.save_agent_checkpoint)
    return policy


def _plain(x):
    return json.loads(json.dumps(x, default=str))


def _check_cache_scenes(cfg: TrainConfig, files: List[str]) -> None:
    """The PDMS cache was scored on these very scene files (``caches.open_verified``: a scene changed under the
    same token since it was scored is refused, naming the remedy: rerun ``cache build``)."""
    if os.path.isfile(os.path.join(cfg.pdms_cache, "header.json")):
        from ..caches.loader import open_verified

        open_verified(cfg.pdms_cache, scene_files=files)


def build_dataset(cfg: TrainConfig, split: Optional[str] = None) -> SceneDataset:
    """Features and targets of the training split, with the builders of the configured agent."""
    agent = build_agent(cfg, "distill", None)
    files = select_scene_files(cfg.scenes, split if split is not None else cfg.train_split, cfg.max_scenes)
    _check_cache_scenes(cfg, files)
    return SceneDataset(files, agent.get_feature_builders(), agent.get_target_builders(), progress=cfg.progress)


def train(
    cfg: TrainConfig, stages=STAGES, resume: bool = False, dataset: Optional[SceneDataset] = None
) -> Dict[str, str]:
    """Run the given stages in order (features computed once); returns {stage: policy path}."""
    dataset = dataset if dataset is not None else build_dataset(cfg)
    return {stage: train_stage(cfg, stage, resume=resume, dataset=dataset) for stage in stages}
