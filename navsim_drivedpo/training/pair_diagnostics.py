"""How sharp a trained policy is, and whether Safety DPO's preference pairs touch its decisions.

:func:`policy_diagnostics` takes a policy's logits on a split and the split's targets (per-anchor PDMS, human
trajectory) and reports, for the Safety DPO pair rules of ``losses/safety_dpo.py`` with K anchors sampled from
that policy:

* sharpness: mean over scenes of the max probability and of the entropy [nats] of the policy (uniform over N
  anchors: 1 / N and log N);
* ``unsafe_decisions``: share of scenes whose decision (the argmax anchor) has PDMS < tau;
* per rule, ``touch``: of the scenes whose decision is unsafe, the share whose pair rejects exactly that decision
  (the *pair-touch rate*: the share of unsafe decisions the DPO pairs push down directly); ``chosen_is_decision``;
  ``pairs`` (share of scenes with a valid pair) and ``decision_sampled`` (decision among the K samples).

Shapes: logits (M, N), PDMS (M, N) in [0, 1], anchors (N, T, 3) and human (M, T, 3) in the ego frame [m, rad].
"""

from __future__ import annotations

import math
from typing import Any, Dict

import torch

from ..losses.safety_dpo import sample_anchors, select_preference_pairs
from ..losses.targets import trajectory_distance, unified_log_target

RULES = ("imitation", "distance", "vanilla", "mode")


def sharpness(logits: torch.Tensor) -> Dict[str, float]:
    """Mean max probability and mean entropy [nats] of softmax(logits) (M, N), and log N for reference."""
    logp = torch.log_softmax(logits.double(), dim=1)
    p = logp.exp()
    return {
        "max_prob": float(p.max(1).values.mean()),
        "entropy": float((-(p * logp).sum(1)).mean()),
        "log_N": math.log(logits.shape[1]),
    }


@torch.no_grad()
def pair_diagnostics(
    logits: torch.Tensor,
    pdms: torch.Tensor,
    anchors: torch.Tensor,
    human: torch.Tensor,
    distillation_config: Any,
    k: int,
    tau: float,
    seed: int = 0,
) -> Dict[str, Any]:
    """Sharpness and per-rule pair statistics (module docstring) of a policy's ``logits`` on M scenes.

    ``distillation_config``: the agent's (w1, w2, use_heading, heading_weight: the unified target the chosen
    anchor maximises). The K samples are drawn with a generator seeded by ``seed`` (the same draw for every rule)."""
    logits, pdms = logits.float(), pdms.float()
    if logits.shape != pdms.shape:
        raise ValueError(f"pair_diagnostics: logits {tuple(logits.shape)} and PDMS {tuple(pdms.shape)} differ")
    dc = distillation_config
    hd = trajectory_distance(
        anchors.float(), human.float(), use_heading=dc.use_heading, heading_weight=dc.heading_weight
    )
    log_target = unified_log_target(hd, pdms, dc)
    decision = logits.argmax(1)
    unsafe = pdms.gather(1, decision[:, None]).squeeze(1) < tau
    n_unsafe = int(unsafe.sum())
    res: Dict[str, Any] = {
        "scenes": int(logits.shape[0]),
        "K": int(k),
        "tau": float(tau),
        **sharpness(logits),
        "unsafe_decisions": float(unsafe.float().mean()),
        "unsafe_decision_scenes": n_unsafe,
    }
    sampled = sample_anchors(logits, k, generator=torch.Generator().manual_seed(seed))
    for rule in RULES:
        chosen, rejected, valid = select_preference_pairs(
            sampled,
            log_target,
            pdms,
            rejection=rule,
            tau=tau,
            human_distance=hd,
            anchors=anchors.float(),
            use_heading=dc.use_heading,
            heading_weight=dc.heading_weight,
            policy_mode=decision,
        )
        touched = int(((rejected == decision) & unsafe & valid).sum())
        res[rule] = {
            "touch": touched / n_unsafe if n_unsafe else float("nan"),
            "touched_scenes": touched,
            "chosen_is_decision": float(((chosen == decision) & valid).float().mean()),
            "pairs": float(valid.float().mean()),
            "decision_sampled": float((sampled == decision[:, None]).any(1).float().mean()),
        }
    return res


@torch.no_grad()
def agent_pair_diagnostics(agent, feats: Dict[str, torch.Tensor], targs: Dict[str, torch.Tensor], k: int, seed: int):
    """:func:`pair_diagnostics` of a DriveDPO ``agent`` (eval mode) on stacked features / targets of a split."""
    agent.eval()
    m = len(next(iter(feats.values())))
    logits = torch.cat([agent({n: v[s : s + 64] for n, v in feats.items()})["logits"] for s in range(0, m, 64)])
    cpu = torch.device("cpu")
    return pair_diagnostics(
        logits,
        targs["score_pdms"],
        agent.objective.anchors_on(cpu),
        agent.objective.human(targs, cpu),
        agent.distillation_config,
        k,
        float(agent.safety_dpo_config.tau),
        seed,
    )
