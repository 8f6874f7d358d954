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

import os
import random
import time
from dataclasses import asdict, dataclass
from typing import Any, Dict, Optional

import numpy as np
import torch

from ..common.atomic import remove_temp_files
from .config import MAX_LR, STAGES, TRAIN_BOUNDS, StageConfig, TrainConfig  # noqa: F401  (re-exported)
from .dataset import (  # noqa: F401  (re-exported: the trainer's data API)
    IMAGE_FEATURE_KEYS,
    SceneDataset,
    build_agent,
    build_dataset,
    build_heldout_dataset,
    check_cache_scenes,
    collate,
    epoch_batches,
    select_scene_files,
)
from .heldout import HeldoutPairs
from .state import MetricsLog, atomic_torch_save, load_resume_state, plain, rng_state, set_rng_state


def _set_batchnorm_eval(module: torch.nn.Module) -> None:
    for m in module.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()


def _scheduler(opt, st: StageConfig, total_steps: int):
    if st.scheduler == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, total_steps))
    if st.scheduler == "constant":
        return torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)
    raise ValueError(f"scheduler: unknown '{st.scheduler}' (constant | cosine)")


@dataclass
class _StageRun:
    """What one stage's epochs share: the config, the agent, its data, optimiser, scheduler and logs."""

    cfg: TrainConfig
    stage: str  # distill | dpo
    loss_name: str  # the stage, or its override ("score"): the output folder and the log's "stage"
    st: StageConfig
    out: str
    agent: Any
    dataset: SceneDataset
    opt: Any
    sched: Any
    log: Optional[MetricsLog] = None
    pair_log: Optional[MetricsLog] = None
    heldout: Optional[HeldoutPairs] = None
    freeze_bn: bool = False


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
    if stage not in STAGES:
        raise ValueError(f"--stage: unknown '{stage}' (distill | dpo)")
    st: StageConfig = getattr(cfg, stage)
    loss_name = loss_override or stage
    out = os.path.join(cfg.out, loss_name)
    os.makedirs(out, exist_ok=True)
    remove_temp_files(out)  # of a checkpoint save interrupted by a kill: never completed, never read
    init_from = _stage_init_from(cfg, stage, st)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    agent = build_agent(cfg, loss_name, init_from)
    _check_cache_vocabulary(cfg, agent, loss_name)
    if dataset is None:
        files = select_scene_files(cfg.scenes, cfg.train_split, cfg.max_scenes)
        check_cache_scenes(cfg, files)
        dataset = SceneDataset(files, agent.get_feature_builders(), agent.get_target_builders(), progress=cfg.progress)
    heldout = None
    if loss_name == "dpo":
        if heldout_dataset is None:
            heldout_dataset = build_heldout_dataset(cfg, agent)
        if heldout_dataset is not None and len(heldout_dataset):
            heldout = HeldoutPairs(agent, heldout_dataset, cfg.batch_size, cfg.seed)  # from the stage-start policy
    freeze_bn = st.freeze_batchnorm if st.freeze_batchnorm is not None else stage == "dpo"
    batches_per_epoch = len(epoch_batches(len(dataset), cfg.batch_size, cfg.seed, 0))
    opt = torch.optim.AdamW(agent.trainable_parameters(), lr=st.lr, weight_decay=st.weight_decay)
    sched = _scheduler(opt, st, st.epochs * batches_per_epoch)
    run = _StageRun(cfg, stage, loss_name, st, out, agent, dataset, opt, sched, heldout=heldout, freeze_bn=freeze_bn)
    last = os.path.join(out, "state_last.pt")
    start_epoch, step = _open_logs(run, last, resume)  # the states go on to ``last``, whichever file resumed
    every = int(agent.settings.objective.safety_dpo.reference_refresh_epochs) if stage == "dpo" else 0
    if heldout is not None and start_epoch == 0:
        run.log.write({"stage": loss_name, "epoch": -1, "step": step, "heldout": True, **heldout.evaluate(agent)})
    for epoch in range(start_epoch, st.epochs):
        t0 = time.perf_counter()
        step, sums = _train_epoch(run, epoch, step, stop_after_steps)
        if sums is None:  # stopped after stop_after_steps, like a kill
            return ""
        _end_epoch(run, epoch, step, sums, time.perf_counter() - t0, every, last)
    policy = os.path.join(out, "policy.pt")
    agent.save_checkpoint(policy)  # atomic (agent.checkpoint.save_agent_checkpoint)
    return policy


def _stage_init_from(cfg: TrainConfig, stage: str, st: StageConfig) -> Optional[str]:
    """The checkpoint the stage starts from: ``st.init_from``; for the DPO stage by default the distillation
    stage's ``policy.pt``, which must exist."""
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
    return init_from


def _check_cache_vocabulary(cfg: TrainConfig, agent, loss_name: str) -> None:
    """The PDMS cache holds scores of the agent's vocabulary (checked when the cache has a header)."""
    if os.path.isfile(os.path.join(cfg.pdms_cache, "header.json")):  # scores of THIS vocabulary, or stop here
        from ..caches.format import check_cache_vocabulary

        check_cache_vocabulary(
            cfg.pdms_cache,
            agent.vocabulary_sha256,
            agent.vocabulary_path or "(agent vocabulary array)",
            f"train {loss_name}: pdms_cache was built for another anchor vocabulary than the agent's",
        )


def _has_state(out: str, last: str) -> bool:
    """Whether a stage folder holds a training state to resume from: ``last`` or an epoch state beside it."""
    return os.path.exists(last) or any(f.startswith("state_epoch") and f.endswith(".pt") for f in os.listdir(out))


def _open_logs(run: _StageRun, last: str, resume: bool) -> tuple:
    """``(start epoch, step)``: with ``resume`` and a saved state (``last``, or an epoch state beside it when
    ``last`` is damaged or missing: :func:`load_resume_state`), the agent, optimiser, scheduler and RNG states
    restored from it and the logs trimmed to its step; otherwise epoch 0, step 0 and fresh logs."""
    metrics, pairs = os.path.join(run.out, "metrics.jsonl"), os.path.join(run.out, "dpo_pairs.jsonl")
    if not (resume and _has_state(run.out, last)):
        run.log, run.pair_log = MetricsLog(metrics), MetricsLog(pairs)
        return 0, 0
    agent = run.agent
    state, src = load_resume_state(run.out, last)
    if state.get("stage") != run.loss_name:
        raise ValueError(f"{src}: is a '{state.get('stage')}' state, not '{run.loss_name}'")
    if state.get("vocabulary_sha256") and state["vocabulary_sha256"] != agent.vocabulary_sha256:
        from ..common.errors import VocabularyMismatchError

        raise VocabularyMismatchError(
            agent.vocabulary_sha256,
            f"the agent's vocabulary {agent.vocabulary_path}",
            state["vocabulary_sha256"],
            f"training state {src}",
            "resume",
        )
    agent.load_state_dict(state["agent"])
    run.opt.load_state_dict(state["optimizer"])
    run.sched.load_state_dict(state["scheduler"])
    set_rng_state(agent, state["rng"])
    start_epoch, step = int(state["epoch"]) + 1, int(state["step"])
    run.log = MetricsLog(metrics, keep_until_step=step)
    run.pair_log = MetricsLog(pairs, keep_until_step=step)
    return start_epoch, step


def _train_epoch(run: _StageRun, epoch: int, step: int, stop_after_steps: Optional[int]) -> tuple:
    """One epoch of optimiser steps, each logged (and its DPO pairs); ``(step, summed loss terms)``, the sums
    None when ``stop_after_steps`` was reached."""
    from tqdm import tqdm

    cfg, agent, dataset = run.cfg, run.agent, run.dataset
    agent.train()
    if run.freeze_bn:
        _set_batchnorm_eval(agent.policy)
    sums: Dict[str, float] = {}
    bar = tqdm(
        epoch_batches(len(dataset), cfg.batch_size, cfg.seed, epoch),
        desc=f"{run.stage} epoch {epoch + 1}/{run.st.epochs}",
        unit="batch",
        disable=not cfg.progress,
        leave=False,
    )
    for idx in bar:
        feats, targs = collate(dataset, idx)
        pred = agent(feats)
        loss = agent.compute_loss(feats, targs, pred)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"{run.stage} epoch {epoch} step {step}: non-finite loss {float(loss)}")
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        run.opt.step()
        run.sched.step()
        step += 1
        terms = dict(agent.last_loss_terms)
        rec = {
            "stage": run.loss_name,
            "epoch": epoch,
            "step": step,
            "lr": run.opt.param_groups[0]["lr"],
            "loss": float(loss.detach()),
            **terms,
        }
        run.log.write(rec)
        pairs = getattr(agent, "last_dpo_pairs", None) if run.loss_name == "dpo" else None
        if pairs is not None:  # inspectable DPO pairs: token, chosen / rejected anchor, margin
            run.pair_log.write({"step": step, "tokens": [dataset.tokens[i] for i in idx], **pairs})
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v
        bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
        if stop_after_steps is not None and step >= stop_after_steps:
            return step, None
    return step, sums


def _end_epoch(run: _StageRun, epoch: int, step: int, sums: Dict[str, float], seconds: float, every: int, last: str):
    """The epoch's mean loss terms and held-out diagnostics logged, pi_ref refreshed every ``every`` epochs, and
    the training state saved (``state_epoch<k>.pt``, the last two kept, and ``state_last.pt``)."""
    agent, n_data, bs = run.agent, len(run.dataset), run.cfg.batch_size
    n = max(1, n_data // bs + (n_data % bs > 0))
    run.log.write(
        {
            "stage": run.loss_name,
            "epoch": epoch,
            "step": step,
            "epoch_end": True,
            "seconds": seconds,
            **{f"mean/{k}": v / n for k, v in sums.items()},
        }
    )
    if run.heldout is not None:  # before the refresh: heldout_ref_* is against this epoch's pi_ref
        rec = {"stage": run.loss_name, "epoch": epoch, "step": step, "heldout": True, **run.heldout.evaluate(agent)}
        run.log.write(rec)
    if every and (epoch + 1) % every == 0:
        agent.refresh_reference()
    state = {
        "stage": run.loss_name,
        "epoch": epoch,
        "step": step,
        "vocabulary_sha256": agent.vocabulary_sha256,
        "agent": agent.state_dict(),
        "optimizer": run.opt.state_dict(),
        "scheduler": run.sched.state_dict(),
        "rng": rng_state(agent),
        "config": plain(asdict(run.cfg)),
    }
    atomic_torch_save(state, os.path.join(run.out, f"state_epoch{epoch + 1:03d}.pt"))
    atomic_torch_save(state, last)
    if epoch >= 1:  # keep the last two epoch states
        old = os.path.join(run.out, f"state_epoch{epoch - 1:03d}.pt")
        if os.path.exists(old):
            os.unlink(old)


def train(
    cfg: TrainConfig, stages=STAGES, resume: bool = False, dataset: Optional[SceneDataset] = None
) -> Dict[str, str]:
    """Run the given stages in order (features computed once); returns {stage: policy path}."""
    dataset = dataset if dataset is not None else build_dataset(cfg)
    return {stage: train_stage(cfg, stage, resume=resume, dataset=dataset) for stage in stages}
