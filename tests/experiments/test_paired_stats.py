"""Paired differences, bootstrap interval, power and the plateau rule (navsim_drivedpo.experiments.paired_stats)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navsim_drivedpo.experiments.paired_stats import (
    _z,
    paired_bootstrap_ci,
    paired_differences,
    pairs_needed,
    plateau_step,
    power,
    summarize_pairs,
)


def test_normal_quantiles():
    assert _z(0.975) == pytest.approx(1.959964, abs=1e-6)
    assert _z(0.8) == pytest.approx(0.841621, abs=1e-6)
    assert _z(0.99) == pytest.approx(2.326348, abs=1e-6)  # rational approximation, not the table
    assert _z(0.01) == pytest.approx(-2.326348, abs=1e-6)
    assert _z(0.6) == pytest.approx(0.253347, abs=1e-6)
    with pytest.raises(ValueError, match="quantile"):
        _z(1.0)


def test_power_and_pairs_needed():
    assert power(1.0) == pytest.approx(1.959964 + 0.841621, abs=1e-5)  # 2.80 SE at 80 % power, 5 % two-sided
    assert power(0.0) == 0.0
    # (2.8016 * 0.1 / 0.01)^2 = 784.9 -> 785 pairs for an effect of 0.01 at a per-pair std of 0.1
    assert pairs_needed(0.1, 0.01) == 785
    with pytest.raises(ValueError, match="effect"):
        pairs_needed(0.1, 0.0)


def test_constant_difference_has_a_zero_width_interval():
    d = np.full((3, 50), 0.02)
    mean, lo, hi, se = paired_bootstrap_ci(d)
    assert mean == pytest.approx(0.02) and lo == pytest.approx(0.02) and hi == pytest.approx(0.02)
    assert se == pytest.approx(0.0, abs=1e-12)


def test_interval_matches_the_normal_interval_for_iid_scenes():
    rng = np.random.default_rng(1)
    d = rng.normal(0.01, 0.1, size=(1, 4000))
    mean, lo, hi, se = paired_bootstrap_ci(d, n_boot=2000)
    se_true = d.std(ddof=1) / math.sqrt(d.size)
    assert se == pytest.approx(se_true, rel=0.1)
    assert (hi - lo) / 2 == pytest.approx(1.96 * se_true, rel=0.12)
    assert lo < mean < hi


def test_seed_resampling_widens_the_interval_when_seeds_disagree():
    rng = np.random.default_rng(2)
    d = rng.normal(0.0, 0.05, size=(4, 500)) + np.array([[-0.03], [0.0], [0.01], [0.04]])
    _, lo_s, hi_s, _ = paired_bootstrap_ci(d, resample_seeds=True)
    _, lo_n, hi_n, _ = paired_bootstrap_ci(d, resample_seeds=False)
    assert hi_s - lo_s > 2 * (hi_n - lo_n)
    assert paired_bootstrap_ci(d, seed=5) == paired_bootstrap_ci(d, seed=5)  # deterministic


def test_summary_fields():
    d = np.zeros((2, 10))
    d[0, :3] = 0.1
    s = summarize_pairs(d)
    assert s.mean == pytest.approx(0.03 / 2)
    assert s.per_seed == [pytest.approx(0.03), 0.0]
    assert s.changed == pytest.approx(3 / 20)
    assert (s.seeds, s.scenes) == (2, 10)
    assert s.mde >= power(s.se_naive) and s.n_for_effect == pairs_needed(s.sd_scene, 0.01)
    assert s.to_dict()["significant"] == s.significant


def test_paired_differences_match_scenes_and_seeds():
    v = {0: {"a": 0.9, "b": 0.5}, 1: {"a": 1.0, "b": 0.0}}
    c = {0: {"b": 0.4, "a": 1.0}, 1: {"a": 1.0, "b": 0.5}}
    np.testing.assert_allclose(paired_differences(v, c), [[-0.1, 0.1], [0.0, -0.5]])
    with pytest.raises(ValueError, match="not scored on the same scenes"):
        paired_differences(v, {0: {"a": 1.0}, 1: c[1]})
    with pytest.raises(ValueError, match="seeds differ"):
        paired_differences(v, {0: c[0]})
    with pytest.raises(ValueError, match="non-finite"):
        summarize_pairs(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match=r"\(seeds, scenes\)"):
        summarize_pairs(np.zeros((2, 2, 2)))


def test_plateau_rule():
    # mean val per step: 0.70, 0.75, 0.753, 0.76 -> the gain of step 2 over step 1 is 0.003 < 0.005: start = 1
    trace = [[0.69, 0.71], [0.74, 0.76], [0.75, 0.756], [0.76, 0.76]]
    assert plateau_step(trace, 0.005) == 1
    assert plateau_step(trace[:2], 0.005) is None  # still gaining: another cycle is needed
    assert plateau_step([[0.8], [0.7]], 0.005) == 0  # a drop counts: more distillation no longer helps
    assert plateau_step(trace, 0.0001) is None  # every cycle gains more than 1e-4
    with pytest.raises(ValueError, match="tol"):
        plateau_step(trace, 0.0)
