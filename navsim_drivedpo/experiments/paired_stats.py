"""Paired differences between two policies trained from the same start and seed, scored on the same scenes.

Everything here is pure numpy on a ``(S, M)`` array ``d`` of per-scene differences (variant − control) for ``S``
seeds and ``M`` scenes: row ``s`` pairs the two runs of seed ``s`` (same starting policy, same data order), column
``i`` is the same scene in every row. Units are those of the score (PDMS, in [0, 1]).

* :func:`paired_bootstrap_ci`: a two-level (seeds, then scenes) percentile bootstrap of the mean difference. Seeds
  are resampled with replacement, then scenes with replacement, **one scene draw shared by every seed** (the scenes
  are the same in every row, so their correlation across seeds is kept). The interval covers both sources of
  variance: which seeds were trained and which scenes were drawn.
* :func:`power`: the smallest true mean difference that a two-sided test at level ``alpha`` detects with
  probability ``power`` given the standard error of the mean, ``(z_{1-alpha/2} + z_power) · SE``, and the number
  of independent scene-seed pairs needed to detect a given effect from the per-scene paired standard deviation.
* :func:`plateau_step`: the converged-start rule of the ``dpo-converged`` preset (docs/ablation.md).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Dict, Optional, Sequence

import numpy as np

__all__ = ["PairedSummary", "paired_differences", "paired_bootstrap_ci", "power", "summarize_pairs", "plateau_step"]

#: standard normal quantiles used by :func:`power` (no scipy dependency)
_Z = {0.8: 0.8416212335729143, 0.9: 1.2815515655446004, 0.95: 1.6448536269514722, 0.975: 1.959963984540054}


def _z(q: float) -> float:
    if q in _Z:
        return _Z[q]
    # Acklam's rational approximation of the normal quantile (|error| < 1.2e-9 on (0, 1))
    if not 0.0 < q < 1.0:
        raise ValueError(f"quantile must be in (0, 1), got {q!r}")
    a = (
        -39.69683028665376,
        220.9460984245205,
        -275.9285104469687,
        138.357751867269,
        -30.66479806614716,
        2.506628277459239,
    )
    b = (-54.47609879822406, 161.5858368580409, -155.6989798598866, 66.80131188771972, -13.28068155288572)
    c = (
        -0.007784894002430293,
        -0.3223964580411365,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    )
    e = (0.007784695709041462, 0.3224671290700398, 2.445134137142996, 3.754408661907416)
    lo = 0.02425
    if q < lo or q > 1 - lo:
        t = math.sqrt(-2 * math.log(q if q < lo else 1 - q))
        x = (((((c[0] * t + c[1]) * t + c[2]) * t + c[3]) * t + c[4]) * t + c[5]) / (
            (((e[0] * t + e[1]) * t + e[2]) * t + e[3]) * t + 1
        )
        return x if q < lo else -x
    r = q - 0.5
    t = r * r
    num = (((((a[0] * t + a[1]) * t + a[2]) * t + a[3]) * t + a[4]) * t + a[5]) * r
    return num / (((((b[0] * t + b[1]) * t + b[2]) * t + b[3]) * t + b[4]) * t + 1)


def _check(d: np.ndarray, name: str = "d") -> np.ndarray:
    d = np.asarray(d, dtype=np.float64)
    if d.ndim == 1:
        d = d[None]
    if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1:
        raise ValueError(f"{name}: expected a (seeds, scenes) array, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError(f"{name}: {int((~np.isfinite(d)).sum())} non-finite per-scene differences")
    return d


def paired_differences(variant: Dict[int, Dict[str, float]], control: Dict[int, Dict[str, float]]) -> np.ndarray:
    """``(S, M)`` differences from per-seed ``{seed: {scene token: score}}`` mappings of the two policies.

    Seeds and scenes are matched by key; every seed must hold the same scenes in both mappings (a missing scene
    is a protocol error, not something to skip silently)."""
    seeds = sorted(variant)
    if sorted(control) != seeds:
        raise ValueError(f"paired_differences: seeds differ ({seeds} vs {sorted(control)})")
    if not seeds:
        raise ValueError("paired_differences: no seeds")
    tokens = sorted(variant[seeds[0]])
    rows = []
    for s in seeds:
        if sorted(variant[s]) != tokens or sorted(control[s]) != tokens:
            raise ValueError(f"paired_differences: seed {s}: the two runs were not scored on the same scenes")
        rows.append([variant[s][t] - control[s][t] for t in tokens])
    return _check(np.asarray(rows))


def paired_bootstrap_ci(
    d: np.ndarray, n_boot: int = 2000, level: float = 0.95, seed: int = 0, resample_seeds: bool = True
) -> tuple:
    """(mean, low, high, bootstrap SE) of the mean of ``d`` (S, M): percentile interval at ``level`` of the
    two-level bootstrap (seeds with replacement if ``resample_seeds`` and S > 1, then one shared draw of scenes).
    Deterministic for a given ``seed``."""
    d = _check(d)
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    S, M = d.shape
    rng = np.random.default_rng(seed)
    means = np.empty(n_boot)
    for b in range(n_boot):
        rows = d[rng.integers(0, S, S)] if (resample_seeds and S > 1) else d
        cols = rng.integers(0, M, M)
        means[b] = rows[:, cols].mean()
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(d.mean()), float(lo), float(hi), float(means.std(ddof=1))


def power(se: float, alpha: float = 0.05, power_: float = 0.8) -> float:
    """Minimum detectable effect: ``(z_{1-alpha/2} + z_{power}) · se`` (two-sided test, normal approximation)."""
    if not se >= 0:
        raise ValueError(f"se must be >= 0, got {se!r}")
    return (_z(1 - alpha / 2) + _z(power_)) * float(se)


def pairs_needed(sd: float, effect: float, alpha: float = 0.05, power_: float = 0.8) -> int:
    """Independent paired observations needed to detect ``effect`` with per-observation std ``sd``."""
    if not effect > 0:
        raise ValueError(f"effect must be > 0, got {effect!r}")
    return int(math.ceil(((_z(1 - alpha / 2) + _z(power_)) * sd / effect) ** 2))


@dataclass
class PairedSummary:
    """One paired comparison: mean difference, its 95 % interval and what the design can detect."""

    mean: float  #: mean of d over seeds and scenes
    low: float  #: bootstrap percentile interval (seeds and scenes)
    high: float
    se_boot: float  #: bootstrap standard error of the mean
    sd_scene: float  #: per-scene paired std (pooled over seeds)
    se_naive: float  #: sd_scene / sqrt(S·M): the SE if every scene-seed pair were independent
    mde: float  #: minimum detectable effect, 80 % power, two-sided 5 %, from the larger of the two SEs
    n_for_effect: int  #: scene-seed pairs needed for ``effect`` from sd_scene (ignores the seed-level variance)
    per_seed: Sequence[float]  #: mean difference per seed
    seeds: int
    scenes: int
    changed: float  #: share of scene-seed pairs with a nonzero difference

    @property
    def significant(self) -> bool:
        return self.low > 0 or self.high < 0

    def to_dict(self) -> Dict[str, object]:
        r = asdict(self)
        r["per_seed"] = [float(x) for x in self.per_seed]
        r["significant"] = self.significant
        return r


def summarize_pairs(d: np.ndarray, effect: float = 0.01, n_boot: int = 2000, seed: int = 0) -> PairedSummary:
    """:class:`PairedSummary` of ``d`` (S, M)."""
    d = _check(d)
    S, M = d.shape
    mean, lo, hi, se_b = paired_bootstrap_ci(d, n_boot=n_boot, seed=seed)
    sd = float(d.std(ddof=1)) if d.size > 1 else 0.0
    se_n = sd / math.sqrt(d.size)
    return PairedSummary(
        mean=mean,
        low=lo,
        high=hi,
        se_boot=se_b,
        sd_scene=sd,
        se_naive=se_n,
        mde=power(max(se_b, se_n)),
        n_for_effect=pairs_needed(sd, effect) if sd > 0 else 0,
        per_seed=[float(x) for x in d.mean(1)],
        seeds=S,
        scenes=M,
        changed=float((d != 0).mean()),
    )


def plateau_step(val_by_step: Sequence[Sequence[float]], tol: float) -> Optional[int]:
    """The converged-start rule. ``val_by_step[c]`` holds the val PDMS of every seed after step ``c`` (step 0 =
    the first distillation stage, step c >= 1 = c more cycles of distillation). Returns the first ``c`` such that
    one more cycle raised the mean val PDMS over seeds by less than ``tol`` (``mean(val[c+1]) - mean(val[c]) <
    tol``; a drop counts: more distillation no longer helps): step c is the converged start and step c + 1 its
    control. None if no such step is in ``val_by_step`` yet (train another cycle, or stop at the cap)."""
    if not tol > 0:
        raise ValueError(f"tol must be > 0, got {tol!r}")
    means = [float(np.mean(v)) for v in val_by_step]
    for c in range(len(means) - 1):
        if means[c + 1] - means[c] < tol:
            return c
    return None
