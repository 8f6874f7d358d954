"""Held-out DPO diagnostics: a fixed set of preference pairs on held-out scenes, built once from the stage-start
policy, and their preference accuracy / margins at every epoch end (``"heldout": true`` lines of
``metrics.jsonl``)."""

from __future__ import annotations

from typing import Dict

import numpy as np
import torch

from .dataset import SceneDataset, collate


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
        dpo_config = agent.settings.objective.safety_dpo
        self.beta = float(dpo_config.beta)
        n = len(dataset)
        self.batches = [np.arange(i, min(i + batch_size, n)) for i in range(0, n, batch_size)]
        gen = torch.Generator().manual_seed(int(seed) * 7919 + 104729)
        chosen, rejected, valid, start_c, start_r = [], [], [], [], []
        was_training = agent.training
        agent.eval()
        with torch.no_grad():
            for idx in self.batches:
                feats, targs = collate(dataset, idx)
                logits = agent(feats)["logits"]
                device = targs["trajectory"].device
                human = agent.objective.human(targs, device).to(logits.device)
                scores = {k: v.to(logits.device) for k, v in agent.objective.score_targets(targs, device).items()}
                res = safety_dpo_loss(
                    logits, logits, agent.objective.anchors_on(agent.device), human, scores, dpo_config, generator=gen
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
                feats, _ = collate(self.dataset, idx)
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
