"""Diagnosis of the proving-ground ablation: do Safety DPO's preference pairs touch the policy's decision?

Reads a finished ``drivedpo ablate --preset proving-ground --out OUT`` folder; for each seed, loads a run's policy
(default ``unified``, the policy every DPO stage starts from), computes its logits on a split (default **val**) and
the pairs each rejection rule would build from it (K = N / 8 anchors sampled from the policy, the trainer's rules),
and reports:

* ``argmax_unsafe``: share of scenes whose decision (the argmax anchor) has PDMS < tau;
* ``rejected_is_unsafe_decision``: of those scenes, how many pairs reject exactly that decision;
* ``chosen_is_decision``: share of pairs whose chosen anchor is the decision;
* ``decision_sampled``: share of scenes whose decision is among the K sampled anchors;
* the peakedness of the policy and of the unified target (max probability, entropy in nats, top-K mass) and the
  rank, under the policy, of the target's best anchor.

    python tools/experiments/dpo_pair_diagnosis.py --out OUT [--variant unified] [--split val] [--seeds 0 1 2]

Writes ``OUT/diagnosis_<variant>_<split>.json`` and prints it.
"""

from __future__ import annotations

import argparse
import json
import math
import os

import torch

from navsim_drivedpo.agent.config_loading import agent_from_yaml
from navsim_drivedpo.common.atomic import atomic_write_json
from navsim_drivedpo.experiments import ablation as A
from navsim_drivedpo.experiments.ablation_config import AblationConfig
from navsim_drivedpo.losses.safety_dpo import sample_anchors, select_preference_pairs
from navsim_drivedpo.losses.targets import trajectory_distance, unified_log_target

RULES = ("imitation", "distance", "vanilla", "mode")


def diagnose(out: str, variant: str, split: str, seed: int) -> dict:
    meta = json.load(open(os.path.join(out, "data.json")))["config"]
    keep = {k: v for k, v in meta.items() if k not in ("dpo_samples", "agent", "variants")}
    cfg = AblationConfig.from_dict(keep, os.path.join(out, "data.json"))
    ov, _, _ = A._variant_setup(cfg, "dpo_imitation")
    ov["vocabulary_path"] = os.path.join(out, f"anchors_{cfg.anchors}.npy")
    r = json.load(open(os.path.join(A._run_dir(out, variant, seed), A.RESULT)))
    agent = agent_from_yaml(cfg.agent, loss="distill", checkpoint_path=os.path.join(out, r["policy"]), **ov)
    agent.initialize()
    agent.eval()
    tokens, feats, targs = A.load_features(out, split)
    with torch.no_grad():
        logits = torch.cat(
            [agent({k: v[s : s + 64] for k, v in feats.items()})["logits"] for s in range(0, len(tokens), 64)]
        ).float()
    pdms = targs["score_pdms"].float()
    tau = float(agent.safety_dpo_config.tau)
    decision = logits.argmax(1)
    unsafe = pdms.gather(1, decision[:, None]).squeeze(1) < tau
    anchors = agent.objective.anchors_on(torch.device("cpu")).float()
    human = agent.objective.human(targs, torch.device("cpu")).float()
    dcfg = agent.distillation_config
    hd = trajectory_distance(anchors, human, use_heading=dcfg.use_heading, heading_weight=dcfg.heading_weight)
    log_target = unified_log_target(hd, pdms, dcfg)
    k = cfg.dpo_samples
    res = {"variant": variant, "split": split, "seed": seed, "scenes": len(tokens), "K": k, "tau": tau}
    res["argmax_unsafe"] = float(unsafe.float().mean())
    res["argmax_unsafe_scenes"] = int(unsafe.sum())
    res["mean_pdms"] = float(pdms.gather(1, decision[:, None]).mean())
    for rule in RULES:
        g = torch.Generator().manual_seed(seed)
        sampled = sample_anchors(logits, k, generator=g)
        chosen, rejected, valid = select_preference_pairs(
            sampled,
            log_target,
            pdms,
            rejection=rule,
            tau=tau,
            human_distance=hd,
            anchors=anchors,
            use_heading=dcfg.use_heading,
            heading_weight=dcfg.heading_weight,
            policy_mode=decision,
        )
        res[rule] = {
            "pairs": float(valid.float().mean()),
            "rejected_is_unsafe_decision": int(((rejected == decision) & unsafe & valid).sum()),
            "chosen_is_decision": float(((chosen == decision) & valid).float().mean()),
            "decision_sampled": float((sampled == decision[:, None]).any(1).float().mean()),
            "sampled_unsafe": float((pdms.gather(1, sampled) < tau).float().mean()),
        }
    p = logits.softmax(1)
    pt = log_target.exp()
    res["policy"] = {
        "max_prob": float(p.max(1).values.mean()),
        "entropy": float((-(p * p.clamp_min(1e-30).log()).sum(1)).mean()),
        f"top{k}_mass": float(p.topk(k, 1).values.sum(1).mean()),
    }
    res["target"] = {
        "max_prob": float(pt.max(1).values.mean()),
        "entropy": float((-(pt * log_target.clamp_min(-1e4)).sum(1)).mean()),
        f"top{k}_mass": float(pt.topk(k, 1).values.sum(1).mean()),
        "best_pdms": float(pdms.gather(1, log_target.argmax(1, keepdim=True)).mean()),
    }
    best = log_target.argmax(1, keepdim=True)
    rank = (logits > logits.gather(1, best)).sum(1).float()
    res["target_best_rank_under_policy"] = {"median": float(rank.median()), "mean": float(rank.mean())}
    res["log_N"] = math.log(logits.shape[1])
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="finished proving-ground ablation folder")
    p.add_argument("--variant", default="unified")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    a = p.parse_args()
    torch.set_num_threads(1)
    rows = [diagnose(a.out, a.variant, a.split, s) for s in a.seeds]
    atomic_write_json(os.path.join(a.out, f"diagnosis_{a.variant}_{a.split}.json"), rows, indent=1)
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
