"""NAVSIM v2.2's two-stage (pseudo closed-loop) aggregation of per-frame EPDMS results (docs/pdms_v2.md §11).

``run_pdm_score.py`` scores every original frame (stage one) and the synthetic frames attached to each
(now, previous) pair of original frames (stage two) with ``pdm_score``; this module reproduces what it does
with those rows afterwards (``SceneAggregator.aggregate_scores``, ``compute_final_scores``,
``calculate_individual_mapping_scores``): the two-frame extended comfort of every pair, the Gaussian weights
of the second-stage frames around the first-stage endpoint, the final scores with EC always included, and the
combined / stage-one / stage-two averages. The per-frame results themselves come from
:func:`.epdms.score_candidates_v2` (or any scorer with NAVSIM's columns); the traffic policy NAVSIM uses for both
stages is the reactive IDM one, which is not part of this module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Sequence, Tuple

import numpy as np

from .comfort_v2 import two_frame_extended_comfort

SIGMA_SQUARED = 0.1
PROPOSAL_INTERVAL_S = 0.1
METRICS = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc")
WEIGHTS = np.array([5.0, 5.0, 2.0, 2.0, 2.0])  # EP, TTC, LK, HC, EC


@dataclass
class FrameScore:
    """One frame's row as ``run_pdm_score`` keeps it.

    metrics: the eight PDMResults metrics after the human filter (nc dac ddc tlc ep ttc lk hc).
    states: (41, 11) simulated states of the submitted trajectory (global). start_time_us: the frame's time.
    endpoint: (2,) global position of the submitted trajectory's last pose; start_point: (2,) the frame's
    rear axle (global)."""

    metrics: Dict[str, float]
    states: np.ndarray
    start_time_us: int
    endpoint: np.ndarray
    start_point: np.ndarray


@dataclass
class TwoStageResult:
    """Per token: ``ec`` (two-frame extended comfort), ``weight`` (1 for first-stage frames, the normalised
    Gaussian weight for second-stage ones), ``score`` (final EPDMS with EC). Summaries (by metric name, plus
    "ec" and "score"): ``combined`` (NAVSIM's extended_pdm_score_combined), ``stage_one``, ``stage_two``."""

    ec: Dict[str, float] = field(default_factory=dict)
    weight: Dict[str, float] = field(default_factory=dict)
    score: Dict[str, float] = field(default_factory=dict)
    combined: Dict[str, float] = field(default_factory=dict)
    stage_one: Dict[str, float] = field(default_factory=dict)
    stage_two: Dict[str, float] = field(default_factory=dict)


def pseudo_closed_loop_weights(endpoint, start_points, sigma_squared: float = SIGMA_SQUARED) -> np.ndarray:
    """exp(-d^2 / (2 sigma^2)) of the distances between a first-stage endpoint and the second-stage start
    points, normalised to sum 1 (uniform when the sum is close to 0 or NaN), as
    ``SceneAggregator.calculate_pseudo_closed_loop_weights``."""
    pts = np.asarray(start_points, dtype=np.float64).reshape(-1, 2)
    x1, y1 = float(endpoint[0]), float(endpoint[1])
    d2 = (x1 - pts[:, 0]) ** 2 + (y1 - pts[:, 1]) ** 2
    w = np.exp(-d2 / (2 * sigma_squared))
    s = w.sum()
    if np.isclose(s, 0.0) or np.isnan(s):
        return np.full(len(pts), 1.0 / len(pts))
    return w / s


def pair_extended_comfort(now: FrameScore, prev: FrameScore, interval_s: float = PROPOSAL_INTERVAL_S) -> float:
    """``SceneAggregator._compute_two_frame_comfort`` of a (now, previous) pair (gap in (0, 0.55) s)."""
    gap = now.start_time_us * 1e-6 - prev.start_time_us * 1e-6
    if not 0 < gap < 0.55:
        raise ValueError(f"invalid frame gap {gap} s (NAVSIM asserts 0 < gap < 0.55)")
    k = round(gap / interval_s)
    return float(two_frame_extended_comfort(np.asarray(now.states)[None], np.asarray(prev.states), k)[0])


def final_score(metrics: Dict[str, float], ec: float) -> float:
    """Two-stage ``compute_final_scores``: multipliers x (weighted metrics incl. EC) / total weight."""
    wm = np.array([[metrics["ep"], metrics["ttc"], metrics["lk"], metrics["hc"], ec]], dtype=np.float64)
    wa = WEIGHTS[None].copy()
    mult = ((metrics["nc"] * metrics["dac"]) * metrics["ddc"]) * metrics["tlc"]
    return float(np.array([mult], dtype=np.float64)[0] * ((wm * wa).sum(axis=1) / wa.sum(axis=1))[0])


def _weighted_average(rows: List[np.ndarray], weights: Sequence[float]) -> np.ndarray:
    if not rows:
        return np.full(len(METRICS) + 2, np.nan)
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if total == 0:
        return np.full(len(METRICS) + 2, np.nan)
    return (np.stack(rows) * w[:, None]).sum(axis=0) / total


def aggregate_two_stage(
    frames: Dict[str, FrameScore],
    mappings: Dict[Tuple[str, str], List[Tuple[str, str]]],
    sigma_squared: float = SIGMA_SQUARED,
) -> TwoStageResult:
    """Everything ``run_pdm_score.py`` computes after scoring: see the module docstring. ``mappings``:
    {(now, previous) original tokens: [(now, previous) second-stage tokens, ...]} (NAVSIM's
    ``reactive_all_mapping``)."""
    out = TwoStageResult()
    for (now, prev), second in mappings.items():
        ec = pair_extended_comfort(frames[now], frames[prev])
        for tok in (now, prev):
            out.ec[tok], out.weight[tok] = ec, 1.0
        for first, idx in ((now, 0), (prev, 1)):
            toks = [pair[idx] for pair in second]
            w = pseudo_closed_loop_weights(frames[first].endpoint, [frames[t].start_point for t in toks], sigma_squared)
            for t, wt in zip(toks, w):
                out.weight[t] = float(wt)
        for a, b in second:
            ec2 = pair_extended_comfort(frames[a], frames[b])
            out.ec[a] = out.ec[b] = ec2
    for tok in out.ec:
        out.score[tok] = final_score(frames[tok].metrics, out.ec[tok])

    def row(tok):
        m = frames[tok].metrics
        return np.array([m[k] for k in METRICS] + [out.ec[tok], out.score[tok]], dtype=np.float64)

    groups, s1, s2 = [], [], []
    for (now, prev), second in mappings.items():
        parts = []
        for first, idx in ((now, 0), (prev, 1)):
            toks = [pair[idx] for pair in second if len(pair) > idx]
            a = _weighted_average([row(first)], [out.weight[first]])
            b = _weighted_average([row(t) for t in toks], [out.weight[t] for t in toks])
            s1.append(a)
            s2.append(b)
            parts.append(a * b)
        groups.append((parts[0] + parts[1]) / 2)
    names = list(METRICS) + ["ec", "score"]

    def mean(rows):
        arr = np.stack(rows)
        with np.errstate(invalid="ignore"):
            return {
                n: float(np.nanmean(arr[:, j])) if np.isfinite(arr[:, j]).any() else float("nan")
                for j, n in enumerate(names)
            }

    out.combined, out.stage_one, out.stage_two = mean(groups), mean(s1), mean(s2)
    return out
