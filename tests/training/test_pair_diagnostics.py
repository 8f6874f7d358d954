"""Sharpness and pair-touch statistics of a policy (navsim_drivedpo.training.pair_diagnostics)."""

from __future__ import annotations

import math

import pytest
import torch

from navsim_drivedpo.losses.config import DistillationConfig
from navsim_drivedpo.training.pair_diagnostics import pair_diagnostics, sharpness


def _anchors(n: int, t: int = 8) -> torch.Tensor:
    a = torch.zeros(n, t, 3)
    a[:, :, 0] = (
        torch.arange(1, t + 1, dtype=torch.float32)[None] * torch.arange(1, n + 1, dtype=torch.float32)[:, None]
    )
    return a


def test_sharpness_of_uniform_and_peaked_policies():
    s = sharpness(torch.zeros(3, 16))
    assert s["max_prob"] == pytest.approx(1 / 16) and s["entropy"] == pytest.approx(math.log(16))
    p = sharpness(torch.tensor([[50.0, 0.0, 0.0, 0.0]]))
    assert p["max_prob"] == pytest.approx(1.0, abs=1e-12) and p["entropy"] == pytest.approx(0.0, abs=1e-12)


def test_touch_rate_counts_pairs_that_reject_the_unsafe_decision():
    n = 4
    anchors = _anchors(n)
    human = anchors[[0, 0]].clone()  # both scenes: the human drives anchor 0
    # scene 0: anchor 0 (the human's) is unsafe and the policy's decision; anchors 1..3 are safe
    # scene 1: every anchor is safe: no unsafe decision
    pdms = torch.tensor([[0.0, 0.9, 0.8, 0.7], [0.9, 0.9, 0.9, 0.9]])
    logits = torch.tensor([[5.0, 0.0, 0.0, 0.0], [5.0, 0.0, 0.0, 0.0]])
    r = pair_diagnostics(logits, pdms, anchors, human, DistillationConfig(), k=n, tau=0.3)
    assert r["unsafe_decisions"] == pytest.approx(0.5) and r["unsafe_decision_scenes"] == 1
    # K = N: every anchor is sampled; the imitation rule rejects the most human-like unsafe anchor = anchor 0 =
    # the decision; the mode rule rejects the decision itself
    assert r["imitation"]["touch"] == pytest.approx(1.0) and r["mode"]["touch"] == pytest.approx(1.0)
    assert r["imitation"]["decision_sampled"] == pytest.approx(1.0)
    assert r["imitation"]["pairs"] == pytest.approx(0.5)  # scene 1 has no unsafe anchor: no pair
    assert r["max_prob"] > 0.9 and r["K"] == n


def test_imitation_rule_misses_a_decision_that_is_not_human_like():
    n = 4
    anchors = _anchors(n)
    human = anchors[[0]].clone()
    # anchors 0 and 3 unsafe; the decision is anchor 3, but the imitation rule rejects the human-like anchor 0
    pdms = torch.tensor([[0.1, 0.9, 0.8, 0.0]])
    logits = torch.tensor([[0.0, 0.0, 0.0, 5.0]])
    r = pair_diagnostics(logits, pdms, anchors, human, DistillationConfig(), k=n, tau=0.3)
    assert r["imitation"]["touch"] == 0.0 and r["imitation"]["touched_scenes"] == 0
    assert r["mode"]["touch"] == 1.0


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="logits"):
        pair_diagnostics(torch.zeros(1, 4), torch.zeros(1, 3), _anchors(4), _anchors(1), DistillationConfig(), 4, 0.3)
