"""Training targets: PDMS from sub-scores, trajectory distances, the unified DriveDPO target.

Conventions
-----------
* Anchors ``(N, T, 3)`` and human trajectories ``(B, T, 3)`` are poses ``(x, y, heading)`` in
  the ego rear-axle frame of the current frame (x forward, y left, metres; heading in radians,
  counter-clockwise from +x).  Pose ``t`` of an anchor and of the human trajectory must refer
  to the same future timestamp (NAVSIM v1.1: T = 8 poses at 0.5 s, 0.5 s … 4.0 s).
* Scores are per anchor, ``(B, N)``: either PDMS directly or a mapping of sub-scores.

Distance used everywhere (similarity, "imitation" rejection, "distance" rejection, the
score-learning imitation target)::

    d(a, â) = sqrt( Σ_t (x_t − x̂_t)² + (y_t − ŷ_t)²  [ + w_h² · |e^{iθ_t} − e^{iθ̂_t}|² ] )

i.e. the Frobenius norm of the (T, 2) xy difference, in metres.  The optional heading term
(``use_heading=True``) uses the chord length ``|e^{iθ} − e^{iθ̂}| = 2·|sin(Δθ/2)|`` which equals
the wrapped angle error to first order, needs no angle wrapping and keeps the metric Euclidean
(so it can be computed with ``torch.cdist``); ``heading_weight`` w_h is in metres per radian.
"""

from __future__ import annotations

from typing import Dict, Mapping, Optional, Tuple, Union

import numpy as np
import torch
import torch.nn.functional as F

from ..scoring.metric_sets import SCORE_COLUMN, SCORE_KEY, V1_1
from .config import SUBSCORE_NAMES, DistillationConfig

__all__ = [
    "SUBSCORE_ALIASES",
    "pdms_from_subscores",
    "resolve_subscores",
    "resolve_pdms",
    "log_pdms",
    "trajectory_features",
    "trajectory_distance",
    "log_similarity",
    "unified_log_target",
    "unified_target_from_trajectories",
]

ScoresLike = Union[torch.Tensor, Mapping[str, torch.Tensor]]

#: Accepted keys for each sub-score (short names and NAVSIM's PDM result column names).
SUBSCORE_ALIASES: Dict[str, Tuple[str, ...]] = {k: (k, V1_1.navsim_names[k]) for k in V1_1.score_inputs}
_PDMS_KEYS = (SCORE_KEY, SCORE_COLUMN, "pdm_score")


def pdms_from_subscores(nc, dac, ep, ttc, c):
    """NAVSIM v1.1 PDM score ``NC · DAC · (5·EP + 5·TTC + 2·C) / 12``.

    Works element-wise on torch tensors, numpy arrays or Python floats (broadcasting as usual);
    returns a torch tensor if any input is one, else a numpy array / numpy scalar.
    NC ∈ {0, 0.5, 1}, DAC ∈ {0, 1}, EP ∈ [0, 1], TTC ∈ {0, 1}, C ∈ {0, 1}.  No clamping here
    (use :func:`resolve_pdms` for sanitised training targets).
    """
    values = (nc, dac, ep, ttc, c)
    if any(isinstance(v, torch.Tensor) for v in values):
        ref = next(v for v in values if isinstance(v, torch.Tensor))
        dtype = ref.dtype if ref.is_floating_point() else torch.get_default_dtype()
        nc, dac, ep, ttc, c = (torch.as_tensor(v, dtype=dtype, device=ref.device) for v in values)
    else:
        nc, dac, ep, ttc, c = (np.asarray(v, dtype=np.float64) for v in values)
    return V1_1.score({"nc": nc, "dac": dac, "ep": ep, "ttc": ttc, "c": c})


def _lookup(scores: Mapping[str, torch.Tensor], aliases: Tuple[str, ...]):
    lowered = {str(k).lower(): k for k in scores.keys()}
    for alias in aliases:
        if alias in lowered:
            return scores[lowered[alias]]
    return None


def _sanitize_unit(x: torch.Tensor) -> torch.Tensor:
    """NaN → 0 (failure), ±inf → clamp, then clamp to [0, 1]."""
    x = torch.as_tensor(x)
    if not x.is_floating_point():
        x = x.to(torch.get_default_dtype())
    return torch.nan_to_num(x, nan=0.0, posinf=1.0, neginf=0.0).clamp(0.0, 1.0)


def resolve_subscores(scores: Mapping[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
    """Return ``{"nc", "dac", "ep", "ttc", "c"} -> (B, N)`` tensors sanitised to [0, 1].

    Keys are matched case-insensitively against :data:`SUBSCORE_ALIASES`.  NaN is treated as
    0 (a failed metric); values are clamped to [0, 1].
    Raises ``ValueError`` naming the missing sub-score.
    """
    out = {}
    for name in SUBSCORE_NAMES:
        value = _lookup(scores, SUBSCORE_ALIASES[name])
        if value is None:
            raise ValueError(
                f"scores: missing sub-score {name!r} (accepted keys {SUBSCORE_ALIASES[name]}); got keys "
                f"{sorted(map(str, scores))}"
            )
        out[name] = _sanitize_unit(value)
    shapes = {tuple(v.shape) for v in out.values()}
    if len(shapes) != 1:
        raise ValueError(f"scores: sub-score shapes differ: { {k: tuple(v.shape) for k, v in out.items()} }")
    return out


def resolve_pdms(scores: ScoresLike) -> torch.Tensor:
    """PDMS ``(B, N)`` from a PDMS tensor or a mapping (``"pdms"`` key or the five sub-scores).

    The result is sanitised for use as a target: NaN → 0, clamped to [0, 1], floating point.
    """
    if isinstance(scores, Mapping):
        direct = _lookup(scores, _PDMS_KEYS)
        if direct is not None:
            return _sanitize_unit(direct)
        s = resolve_subscores(scores)
        return _sanitize_unit(pdms_from_subscores(s["nc"], s["dac"], s["ep"], s["ttc"], s["c"]))
    if isinstance(scores, np.ndarray):
        scores = torch.from_numpy(scores)
    if not isinstance(scores, torch.Tensor):
        raise ValueError(f"scores: expected a (B, N) tensor or a mapping of sub-scores, got {type(scores).__name__}")
    return _sanitize_unit(scores)


def log_pdms(pdms: torch.Tensor, floor: float) -> torch.Tensor:
    """``max(log PDMS, floor)`` element-wise; finite for every PDMS in [0, 1] (PDMS = 0 → floor)."""
    pdms = _sanitize_unit(pdms)
    return torch.log(pdms).clamp_min(float(floor))


def trajectory_features(
    trajectories: torch.Tensor, *, use_heading: bool = False, heading_weight: float = 1.0
) -> torch.Tensor:
    """Flatten poses ``(..., T, 3)`` into features ``(..., D)`` whose Euclidean distance is ``d``.

    D = 2T (x, y per pose) or 4T with heading (adds ``w_h·cos θ, w_h·sin θ`` per pose).
    """
    if trajectories.shape[-1] < (3 if use_heading else 2):
        raise ValueError(
            f"trajectories: last dim must hold (x, y{', heading' if use_heading else ''}), got shape "
            f"{tuple(trajectories.shape)}"
        )
    xy = trajectories[..., :2]
    if use_heading:
        theta = trajectories[..., 2]
        hw = float(heading_weight)
        xy = torch.cat([xy, torch.stack([hw * torch.cos(theta), hw * torch.sin(theta)], dim=-1)], dim=-1)
    return xy.flatten(start_dim=-2)


def trajectory_distance(
    anchors: torch.Tensor, human: torch.Tensor, *, use_heading: bool = False, heading_weight: float = 1.0
) -> torch.Tensor:
    """Distance (metres) between every anchor and each human trajectory.

    Args:
        anchors: ``(N, T, 3)`` anchor poses (x, y, heading), ego rear-axle frame, metres/rad.
        human: ``(B, T, 3)`` human (log-replay) poses at the anchors' timestamps, same frame.
        use_heading, heading_weight: see module docstring (heading excluded by default).

    Returns:
        ``(B, N)`` float tensor, ``d[b, i] = ‖anchors[i, :, :2] − human[b, :, :2]‖_F`` (plus the
        heading term if enabled).  Computed exactly (no ``‖a‖² + ‖b‖² − 2ab`` expansion).
    """
    if anchors.ndim != 3:
        raise ValueError(f"anchors: expected shape (N, T, 3), got {tuple(anchors.shape)}")
    if human.ndim != 3:
        raise ValueError(f"human: expected shape (B, T, 3), got {tuple(human.shape)}")
    if anchors.shape[1] != human.shape[1]:
        raise ValueError(
            f"human: has T={human.shape[1]} poses but anchors have T={anchors.shape[1]}; "
            "resample the human trajectory to the anchor timestamps"
        )
    dtype = torch.promote_types(anchors.dtype, human.dtype)
    if not dtype.is_floating_point:
        dtype = torch.get_default_dtype()
    anchors = anchors.to(device=human.device, dtype=dtype)
    human = human.to(dtype=dtype)
    fa = trajectory_features(anchors, use_heading=use_heading, heading_weight=heading_weight)
    fh = trajectory_features(human, use_heading=use_heading, heading_weight=heading_weight)
    return torch.cdist(fh, fa, p=2.0, compute_mode="donot_use_mm_for_euclid_dist")


def log_similarity(distance: torch.Tensor) -> torch.Tensor:
    """``log Sim = log_softmax(−d)`` over the anchor dimension; ``(B, N) -> (B, N)``."""
    return F.log_softmax(-distance, dim=-1)


def unified_log_target(
    distance: torch.Tensor, scores: ScoresLike, config: Optional[DistillationConfig] = None
) -> torch.Tensor:
    """``log p_unified = log_softmax(w1 · log Sim + w2 · max(log PDMS, floor))``.

    Args:
        distance: ``(B, N)`` metres, from :func:`trajectory_distance`.
        scores: ``(B, N)`` PDMS or a mapping of sub-scores (see :func:`resolve_pdms`).
        config: weights and floor; ``DistillationConfig()`` if None.

    Returns:
        ``(B, N)`` normalised log-probabilities, finite for every score content (all zero,
        all one, NaN → 0, out-of-range values clamped).  With all PDMS equal (e.g. all zero)
        the PDMS term cancels and the target is ``softmax(−w1 · d)``.  Not differentiated
        (targets are constants): the result is detached.
    """
    config = config if config is not None else DistillationConfig()
    pdms = resolve_pdms(scores).to(device=distance.device)
    if pdms.shape != distance.shape:
        raise ValueError(f"scores: shape {tuple(pdms.shape)} does not match distance {tuple(distance.shape)}")
    with torch.no_grad():
        dist = distance.detach().float()
        logits = config.w1 * log_similarity(dist) + config.w2 * log_pdms(pdms.float(), config.pdms_log_floor)
        return F.log_softmax(logits, dim=-1)


def unified_target_from_trajectories(
    anchors: torch.Tensor, human: torch.Tensor, scores: ScoresLike, config: Optional[DistillationConfig] = None
) -> Tuple[torch.Tensor, torch.Tensor]:
    """Convenience: ``(log p_unified (B, N), distance (B, N))`` from anchors and human poses."""
    config = config if config is not None else DistillationConfig()
    with torch.no_grad():
        distance = trajectory_distance(
            anchors.detach(), human.detach(), use_heading=config.use_heading, heading_weight=config.heading_weight
        )
    return unified_log_target(distance, scores, config), distance
