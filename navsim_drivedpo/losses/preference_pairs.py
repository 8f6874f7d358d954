"""On-policy preference pairs of Safety DPO (paper §4.3, steps 1-3 of :mod:`navsim_drivedpo.losses.safety_dpo`):
K anchors sampled from the policy, the chosen anchor (highest ``p_unified`` among them) and the rejected one by
strategy (``imitation`` / ``distance`` / ``vanilla`` / ``mode``). Shapes: logits and targets ``(B, N)``, sampled
indices ``(B, K)``, anchors ``(N, T, 3)`` poses (ego rear-axle frame, metres / rad)."""

from __future__ import annotations

from typing import Optional, Tuple

import torch
import torch.nn.functional as F

from ..scoring.metric_sets import TAU
from .targets import trajectory_features


def _uniform(shape, generator: Optional[torch.Generator], device: torch.device, dtype=torch.float32) -> torch.Tensor:
    gen_device = generator.device if generator is not None else device
    u = torch.rand(shape, generator=generator, device=gen_device, dtype=dtype)
    return u.to(device)


def sample_anchors(
    logits: torch.Tensor,
    num_samples: int,
    *,
    with_replacement: bool = False,
    generator: Optional[torch.Generator] = None,
) -> torch.Tensor:
    """Draw anchor indices from ``softmax(logits)`` (no gradient).

    Args:
        logits: ``(B, N)`` policy logits (finite).
        num_samples: K.  Without replacement at most N are drawn (all N if K >= N).
        with_replacement: True → ``torch.multinomial(..., replacement=True)``; False →
            Gumbel-top-k (K distinct anchors, in decreasing perturbed-logit order).
        generator: optional ``torch.Generator`` (any device; the draws are made on its device
            and moved to ``logits.device``, so a CPU generator gives the same indices anywhere).

    Returns:
        ``(B, K)`` int64 anchor indices on ``logits.device``.
    """
    if logits.ndim != 2:
        raise ValueError(f"logits: expected shape (B, N), got {tuple(logits.shape)}")
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples: must be an int >= 1, got {num_samples!r}")
    b, n = logits.shape
    with torch.no_grad():
        log_pi = F.log_softmax(logits.detach().float(), dim=-1)
        if with_replacement:
            probs = log_pi.exp()
            if generator is not None and generator.device != probs.device:
                probs = probs.to(generator.device)
            idx = torch.multinomial(probs, num_samples, replacement=True, generator=generator)
            return idx.to(logits.device)
        k = min(num_samples, n)
        u = _uniform((b, n), generator, logits.device)
        tiny = torch.finfo(u.dtype).tiny
        gumbel = -torch.log(-torch.log(u.clamp(min=tiny, max=1.0 - 1e-7)))
        return torch.topk(log_pi + gumbel, k, dim=-1, sorted=True).indices


def select_preference_pairs(
    sampled: torch.Tensor,
    log_target: torch.Tensor,
    pdms: torch.Tensor,
    *,
    rejection: str = "imitation",
    tau: float = TAU,
    human_distance: Optional[torch.Tensor] = None,
    anchors: Optional[torch.Tensor] = None,
    use_heading: bool = False,
    heading_weight: float = 1.0,
    policy_mode: Optional[torch.Tensor] = None,
) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Chosen / rejected anchors among the sampled ones.

    Args:
        sampled: ``(B, K)`` int64 anchor indices (duplicates allowed).
        log_target: ``(B, N)`` log p_unified (the chosen anchor maximises it).
        pdms: ``(B, N)`` PDMS in [0, 1] (an anchor is eligible as rejected iff PDMS < tau).
        rejection: ``"imitation"`` | ``"distance"`` | ``"vanilla"`` | ``"mode"``.
        tau: PDMS threshold.
        human_distance: ``(B, N)`` metres to the human trajectory; required for ``"imitation"``.
        anchors: ``(N, T, 3)`` anchor poses; required for ``"distance"``.
        use_heading, heading_weight: distance settings for ``"distance"``.
        policy_mode: ``(B,)`` int64 argmax of the policy; required for ``"mode"``.

    Returns:
        ``(chosen, rejected, valid)``: ``(B,)`` int64 anchor indices and a ``(B,)`` bool mask.
        ``chosen`` is always a sampled anchor; ``rejected`` is -1 where no anchor is eligible;
        ``valid`` is False where no anchor is eligible or rejected == chosen.
    """
    if sampled.ndim != 2 or log_target.ndim != 2 or pdms.shape != log_target.shape:
        raise ValueError(
            f"sampled (B, K), log_target (B, N), pdms (B, N) expected; got {tuple(sampled.shape)}, "
            f"{tuple(log_target.shape)}, {tuple(pdms.shape)}"
        )
    if sampled.shape[0] != log_target.shape[0]:
        raise ValueError(f"sampled: batch {sampled.shape[0]} != log_target batch {log_target.shape[0]}")
    sampled = sampled.to(device=log_target.device, dtype=torch.long)
    with torch.no_grad():
        target_s = log_target.detach().gather(1, sampled)  # (B, K)
        chosen_pos = target_s.argmax(dim=1, keepdim=True)  # (B, 1)
        chosen = sampled.gather(1, chosen_pos).squeeze(1)  # (B,)

        if rejection == "vanilla":
            rejected_pos = target_s.argmin(dim=1, keepdim=True)
            has_rejected = torch.ones_like(chosen, dtype=torch.bool)
        elif rejection in ("imitation", "distance", "mode"):
            eligible = pdms.detach().to(log_target.device).gather(1, sampled) < tau  # (B, K)
            key = _rejection_key(
                rejection, sampled, chosen, log_target, human_distance, anchors, use_heading, heading_weight
            )
            key = key.float().masked_fill(~eligible, float("inf"))
            rejected_pos = key.argmin(dim=1, keepdim=True)
            has_rejected = eligible.any(dim=1)
        else:
            raise ValueError(
                f"rejection: must be one of ('imitation', 'distance', 'vanilla', 'mode'), got {rejection!r}"
            )

        rejected = sampled.gather(1, rejected_pos).squeeze(1)
        if rejection == "mode":
            if policy_mode is None or policy_mode.shape != chosen.shape:
                raise ValueError(f"policy_mode: required for rejection='mode', shape {tuple(chosen.shape)}")
            mode = policy_mode.detach().to(device=log_target.device, dtype=torch.long)
            mode_unsafe = pdms.detach().to(log_target.device).gather(1, mode[:, None]).squeeze(1) < tau
            rejected = torch.where(mode_unsafe, mode, rejected)
            has_rejected = has_rejected | mode_unsafe
        rejected = torch.where(has_rejected, rejected, torch.full_like(rejected, -1))
        valid = has_rejected & (rejected != chosen)
    return chosen, rejected, valid


def _rejection_key(
    rejection: str,
    sampled: torch.Tensor,
    chosen: torch.Tensor,
    log_target: torch.Tensor,
    human_distance: Optional[torch.Tensor],
    anchors: Optional[torch.Tensor],
    use_heading: bool,
    heading_weight: float,
) -> torch.Tensor:
    """``(B, K)`` what the rejected anchor minimises among the eligible sampled ones: the distance to the human
    trajectory (``imitation``, ``mode``) or to the chosen anchor (``distance``), metres."""
    if rejection in ("imitation", "mode"):
        if human_distance is None:
            raise ValueError(f"human_distance: required for rejection={rejection!r}")
        if human_distance.shape != log_target.shape:
            raise ValueError(f"human_distance: expected {tuple(log_target.shape)}, got {tuple(human_distance.shape)}")
        return human_distance.detach().to(log_target.device).gather(1, sampled)
    if anchors is None:
        raise ValueError("anchors: required for rejection='distance'")
    if anchors.ndim != 3 or anchors.shape[0] != log_target.shape[1]:
        raise ValueError(f"anchors: expected (N={log_target.shape[1]}, T, 3), got {tuple(anchors.shape)}")
    feats = trajectory_features(
        anchors.detach().to(log_target.device).float(), use_heading=use_heading, heading_weight=heading_weight
    )  # (N, D)
    chosen_f = feats[chosen].unsqueeze(1)  # (B, 1, D)
    sampled_f = feats[sampled]  # (B, K, D)
    return torch.cdist(chosen_f, sampled_f, compute_mode="donot_use_mm_for_euclid_dist").squeeze(1)
