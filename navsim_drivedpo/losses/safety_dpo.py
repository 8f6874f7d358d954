"""Safety DPO (paper §4.3): on-policy preference pairs over the anchor vocabulary.

Per sample b (all steps vectorised over the batch and over the K samples):

1. Draw K anchors from ``π_θ = softmax(logits)`` (detached): without replacement by default
   (Gumbel-top-k; exact equivalent of sequential multinomial sampling without replacement),
   or with replacement (``torch.multinomial``).  A ``torch.Generator`` makes it deterministic.
2. Chosen ``a_w`` = the sampled anchor with the highest ``p_unified`` (the distillation target).
3. Rejected ``a_l`` by strategy, among the K sampled anchors:

   * ``"imitation"`` (default): the anchor closest to the human trajectory among those with
     PDMS < tau — "looks human-like but is unsafe";
   * ``"distance"``: the anchor closest to ``a_w`` among those with PDMS < tau;
   * ``"vanilla"``: the anchor with the lowest ``p_unified`` (no PDMS filter);
   * ``"mode"`` (ours, not the paper's; a supplementary ablation): the policy's own decision, the argmax of
     ``π_θ`` (added to the sampled set), when its PDMS < tau; otherwise the ``"imitation"`` choice.  The
     proving ground found that the paper's rules almost never pair the anchor the policy would output
     (docs/ablation.md), so lowering the rejected anchors rarely changes a decision; this rule targets it.

   Distances are the same metric as the similarity (``targets.trajectory_distance`` with the
   distillation config's heading settings).  Ties go to the first sampled position.
4. A sample with no eligible rejected anchor, or whose rejected anchor equals the chosen one,
   is masked out of the DPO term (counted in ``num_masked``; indices reported as -1).

Loss::

    margin = β · [(log π_θ(a_w) − log π_ref(a_w)) − (log π_θ(a_l) − log π_ref(a_l))]
    L_DPO  = mean over unmasked pairs of −log σ(margin)       (0 if every pair is masked)
    L_KL   = mean over the batch of KL(π_θ ‖ π_ref)            (exact, over all N anchors)
    L_dist = KL(p_unified ‖ π_θ)                               (see ``distillation``)
    total  = L_DPO + kl_weight · L_KL + distill_weight · L_dist

π_ref is frozen: its logits are detached.  Refreshing π_ref (``reference_refresh_epochs``) is
the trainer's job.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import torch
import torch.nn.functional as F

from .config import SafetyDPOConfig
from .distillation import distillation_loss, kl_divergence
from .preference_pairs import sample_anchors, select_preference_pairs
from .targets import ScoresLike, resolve_pdms, trajectory_distance, unified_log_target

__all__ = [
    "sample_anchors",
    "select_preference_pairs",
    "dpo_loss",
    "SafetyDPOResult",
    "safety_dpo_loss",
    "SafetyDPOLoss",
    "preference_diagnostics",
]


def dpo_loss(
    policy_chosen_logps: torch.Tensor,
    policy_rejected_logps: torch.Tensor,
    reference_chosen_logps: torch.Tensor,
    reference_rejected_logps: torch.Tensor,
    *,
    beta: float = 0.1,
    valid: Optional[torch.Tensor] = None,
) -> Tuple[torch.Tensor, torch.Tensor]:
    """DPO loss ``−log σ(margin)`` with ``margin = β·((π_w − ref_w) − (π_l − ref_l))`` (log-probs).

    Args:
        *_logps: ``(B,)`` log-probabilities of the chosen / rejected anchors.
        beta: β > 0.
        valid: optional ``(B,)`` bool mask of the pairs that count.

    Returns:
        ``(loss, margin)``: scalar mean of ``−log σ(margin)`` over valid pairs (0.0, still
        attached to the graph, when no pair is valid) and the per-pair ``margin`` ``(B,)``
        (β times the implicit reward difference; entries of invalid pairs are 0).
    """
    if beta <= 0:
        raise ValueError(f"beta: must be > 0, got {beta!r}")
    ref_w = reference_chosen_logps.detach()
    ref_l = reference_rejected_logps.detach()
    margin = beta * ((policy_chosen_logps - ref_w) - (policy_rejected_logps - ref_l))
    if valid is None:
        valid = torch.ones_like(margin, dtype=torch.bool)
    valid = valid.to(device=margin.device, dtype=torch.bool)
    margin = torch.where(valid, margin, torch.zeros_like(margin))
    per_pair = torch.where(valid, F.softplus(-margin), torch.zeros_like(margin))  # −log σ(m)
    loss = per_pair.sum() / valid.sum().clamp_min(1).to(per_pair.dtype)
    return loss, margin


@dataclass
class SafetyDPOResult:
    """Everything :func:`safety_dpo_loss` computes.

    Scalars are 0-dim tensors; ``loss``, ``dpo_loss``, ``kl_loss`` and ``distill_loss`` carry
    gradients, the statistics are detached.

    Attributes:
        loss: total ``dpo_loss + kl_weight · kl_loss + distill_weight · distill_loss``.
        dpo_loss: mean ``−log σ(margin)`` over the unmasked pairs (0 if none).
        kl_loss: batch mean of KL(π_θ ‖ π_ref).
        distill_loss: KL(p_unified ‖ π_θ), batch mean.
        reward_margin: mean margin over the unmasked pairs (0 if none).
        preference_accuracy: share of unmasked pairs with margin > 0 (0 if none).
        num_pairs: number of unmasked pairs; num_masked: B − num_pairs.
        chosen, rejected: ``(B,)`` anchor indices, -1 where masked.
        valid: ``(B,)`` bool, the unmasked pairs.
        margins: ``(B,)`` per-pair margins (0 where masked).
        sampled: ``(B, K)`` the sampled anchor indices.
    """

    loss: torch.Tensor
    dpo_loss: torch.Tensor
    kl_loss: torch.Tensor
    distill_loss: torch.Tensor
    reward_margin: torch.Tensor
    preference_accuracy: torch.Tensor
    num_pairs: int
    num_masked: int
    chosen: torch.Tensor
    rejected: torch.Tensor
    valid: torch.Tensor
    margins: torch.Tensor
    sampled: torch.Tensor

    def log_dict(self, prefix: str = "dpo/") -> Dict[str, float]:
        """Python floats for a logger."""
        return {
            f"{prefix}loss": float(self.loss.detach()),
            f"{prefix}dpo_loss": float(self.dpo_loss.detach()),
            f"{prefix}kl_loss": float(self.kl_loss.detach()),
            f"{prefix}distill_loss": float(self.distill_loss.detach()),
            f"{prefix}reward_margin": float(self.reward_margin),
            f"{prefix}preference_accuracy": float(self.preference_accuracy),
            f"{prefix}num_pairs": float(self.num_pairs),
            f"{prefix}num_masked": float(self.num_masked),
        }


def safety_dpo_loss(
    logits: torch.Tensor,
    reference_logits: torch.Tensor,
    anchors: torch.Tensor,
    human: torch.Tensor,
    scores: ScoresLike,
    config: Optional[SafetyDPOConfig] = None,
    *,
    generator: Optional[torch.Generator] = None,
    sampled: Optional[torch.Tensor] = None,
) -> SafetyDPOResult:
    """Safety DPO loss for one batch.

    Args:
        logits: ``(B, N)`` policy logits π_θ (with gradient).
        reference_logits: ``(B, N)`` frozen reference logits π_ref (detached here).
        anchors: ``(N, T, 3)`` anchor poses (x, y, heading), ego rear-axle frame, metres / rad.
        human: ``(B, T, 3)`` human trajectory at the anchors' timestamps, same frame.
        scores: ``(B, N)`` cached PDMS or a mapping of sub-scores (NC, DAC, EP, TTC, C).
        config: ``SafetyDPOConfig()`` if None.
        generator: ``torch.Generator`` for the sampling (determinism).
        sampled: optional precomputed ``(B, K)`` anchor indices (skips the sampling).

    Returns:
        :class:`SafetyDPOResult`.
    """
    config = config if config is not None else SafetyDPOConfig()
    b, _ = _check_shapes(logits, reference_logits, anchors, human)
    device = logits.device
    pdms = resolve_pdms(scores).to(device=device, dtype=torch.float32)
    if pdms.shape != logits.shape:
        raise ValueError(f"scores: expected PDMS of shape {tuple(logits.shape)}, got {tuple(pdms.shape)}")

    with torch.no_grad():
        log_target, sampled, chosen, rejected, valid = _pairs(
            logits, anchors, human, pdms, config, generator=generator, sampled=sampled
        )
        log_ref = F.log_softmax(reference_logits.detach().float(), dim=-1)

    log_pi = F.log_softmax(logits.float(), dim=-1)
    chosen_g = chosen.clamp_min(0).unsqueeze(1)
    rejected_g = rejected.clamp_min(0).unsqueeze(1)
    dpo, margins = dpo_loss(
        log_pi.gather(1, chosen_g).squeeze(1),
        log_pi.gather(1, rejected_g).squeeze(1),
        log_ref.gather(1, chosen_g).squeeze(1),
        log_ref.gather(1, rejected_g).squeeze(1),
        beta=config.beta,
        valid=valid,
    )
    kl = kl_divergence(log_pi, log_ref).mean()
    distill = distillation_loss(logits, log_target)
    total = dpo + config.kl_weight * kl + config.distill_weight * distill

    with torch.no_grad():
        num_pairs = int(valid.sum())
        denom = max(num_pairs, 1)
        margins_d = margins.detach()
        reward_margin = margins_d.sum() / denom
        accuracy = ((margins_d > 0) & valid).sum().float() / denom
        minus_one = torch.full_like(chosen, -1)
    return SafetyDPOResult(
        loss=total,
        dpo_loss=dpo,
        kl_loss=kl,
        distill_loss=distill,
        reward_margin=reward_margin,
        preference_accuracy=accuracy,
        num_pairs=num_pairs,
        num_masked=b - num_pairs,
        chosen=torch.where(valid, chosen, minus_one),
        rejected=torch.where(valid, rejected, minus_one),
        valid=valid,
        margins=margins_d,
        sampled=sampled,
    )


def _pairs(
    logits: torch.Tensor,
    anchors: torch.Tensor,
    human: torch.Tensor,
    pdms: torch.Tensor,
    config: SafetyDPOConfig,
    *,
    generator: Optional[torch.Generator],
    sampled: Optional[torch.Tensor],
) -> tuple:
    """``(log p_unified (B, N), sampled (B, K), chosen (B,), rejected (B,), valid (B,))`` of one batch (no
    gradient): the distillation target from the human distances and PDMS, K anchors sampled from the policy
    (unless given), and the pairs by ``config.rejection``."""
    dcfg = config.distillation
    device = logits.device
    human_distance = trajectory_distance(
        anchors.detach().to(device),
        human.detach().to(device),
        use_heading=dcfg.use_heading,
        heading_weight=dcfg.heading_weight,
    ).float()
    log_target = unified_log_target(human_distance, pdms, dcfg)
    if sampled is None:
        sampled = sample_anchors(
            logits, config.num_samples, with_replacement=config.with_replacement, generator=generator
        )
    chosen, rejected, valid = select_preference_pairs(
        sampled,
        log_target,
        pdms,
        rejection=config.rejection,
        tau=config.tau,
        human_distance=human_distance,
        anchors=anchors,
        use_heading=dcfg.use_heading,
        heading_weight=dcfg.heading_weight,
        policy_mode=logits.detach().argmax(dim=1) if config.rejection == "mode" else None,
    )
    return log_target, sampled, chosen, rejected, valid


def _check_shapes(logits: torch.Tensor, reference_logits: torch.Tensor, anchors: torch.Tensor, human: torch.Tensor):
    """``(B, N)`` of the batch, after checking logits ``(B, N)``, reference logits ``(B, N)``, anchors
    ``(N, T, 3)`` and human trajectories ``(B, T, 3)``."""
    if logits.ndim != 2:
        raise ValueError(f"logits: expected shape (B, N), got {tuple(logits.shape)}")
    if reference_logits.shape != logits.shape:
        raise ValueError(f"reference_logits: expected {tuple(logits.shape)}, got {tuple(reference_logits.shape)}")
    b, n = logits.shape
    if anchors.ndim != 3 or anchors.shape[0] != n:
        raise ValueError(f"anchors: expected (N={n}, T, 3), got {tuple(anchors.shape)}")
    if human.ndim != 3 or human.shape[0] != b:
        raise ValueError(f"human: expected (B={b}, T, 3), got {tuple(human.shape)}")
    return b, n


class SafetyDPOLoss:
    """Callable holding the config and the anchor vocabulary.

    ``loss_fn = SafetyDPOLoss(anchors, config, seed=0)`` then
    ``result = loss_fn(logits, reference_logits, human, scores)``.  With ``seed`` (or an explicit
    ``generator``) the sampling is deterministic; the generator is a CPU generator, so the same
    seed gives the same pairs on CPU and GPU.
    """

    def __init__(
        self,
        anchors: torch.Tensor,
        config: Optional[SafetyDPOConfig] = None,
        *,
        seed: Optional[int] = None,
        generator: Optional[torch.Generator] = None,
    ):
        if anchors.ndim != 3:
            raise ValueError(f"anchors: expected shape (N, T, 3), got {tuple(anchors.shape)}")
        if seed is not None and generator is not None:
            raise ValueError("seed: pass either seed or generator, not both")
        self.anchors = anchors.detach()
        self.config = config if config is not None else SafetyDPOConfig()
        if generator is None and seed is not None:
            generator = torch.Generator().manual_seed(int(seed))
        self.generator = generator
        self._anchor_cache: Dict[torch.device, torch.Tensor] = {}

    def _anchors_on(self, device: torch.device) -> torch.Tensor:
        if device not in self._anchor_cache:
            self._anchor_cache[device] = self.anchors.to(device)
        return self._anchor_cache[device]

    def __call__(
        self,
        logits: torch.Tensor,
        reference_logits: torch.Tensor,
        human: torch.Tensor,
        scores: ScoresLike,
        *,
        sampled: Optional[torch.Tensor] = None,
    ) -> SafetyDPOResult:
        return safety_dpo_loss(
            logits,
            reference_logits,
            self._anchors_on(logits.device),
            human,
            scores,
            self.config,
            generator=self.generator,
            sampled=sampled,
        )


def preference_diagnostics(
    policy_chosen_logps: torch.Tensor,
    policy_rejected_logps: torch.Tensor,
    reference_chosen_logps: torch.Tensor,
    reference_rejected_logps: torch.Tensor,
    *,
    beta: float = 0.1,
    valid: Optional[torch.Tensor] = None,
    prefix: str = "",
) -> Dict[str, float]:
    """Preference accuracy and mean implicit reward margin of fixed pairs (no gradient).

    ``margin = β·[(log π(c) − log π_ref(c)) − (log π(r) − log π_ref(r))]`` as in :func:`dpo_loss`;
    ``pref_acc`` is the share of valid pairs with margin > 0 (a pair with margin exactly 0, e.g.
    π = π_ref, counts as not preferred).  ``logp_chosen`` / ``logp_rejected`` are the mean
    policy log-probabilities, ``dlogp_*`` their mean change against the reference, and
    ``logp_acc`` the share of pairs where the policy itself ranks chosen above rejected
    (log π(c) > log π(r), independent of any reference).  Keys are prefixed with ``prefix``.
    """
    if beta <= 0:
        raise ValueError(f"beta: must be > 0, got {beta!r}")
    with torch.no_grad():
        pc, pr = policy_chosen_logps.detach().double(), policy_rejected_logps.detach().double()
        rc, rr = reference_chosen_logps.detach().double(), reference_rejected_logps.detach().double()
        if valid is None:
            valid = torch.ones_like(pc, dtype=torch.bool)
        valid = valid.to(device=pc.device, dtype=torch.bool)
        n = int(valid.sum())
        out = {"pairs": float(n)}
        if n == 0:
            out.update(
                {
                    k: 0.0
                    for k in (
                        "pref_acc",
                        "margin",
                        "logp_chosen",
                        "logp_rejected",
                        "dlogp_chosen",
                        "dlogp_rejected",
                        "logp_acc",
                    )
                }
            )
        else:
            pc, pr, rc, rr = pc[valid], pr[valid], rc[valid], rr[valid]
            margin = beta * ((pc - rc) - (pr - rr))
            out.update(
                {
                    "pref_acc": float((margin > 0).double().mean()),
                    "margin": float(margin.mean()),
                    "logp_chosen": float(pc.mean()),
                    "logp_rejected": float(pr.mean()),
                    "dlogp_chosen": float((pc - rc).mean()),
                    "dlogp_rejected": float((pr - rr).mean()),
                    "logp_acc": float((pc > pr).double().mean()),
                }
            )
    return {f"{prefix}{k}": v for k, v in out.items()}
