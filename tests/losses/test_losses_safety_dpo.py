import math

import pytest
import torch

from navsim_drivedpo.losses.config import DistillationConfig, SafetyDPOConfig
from navsim_drivedpo.losses.safety_dpo import (
    SafetyDPOLoss,
    dpo_loss,
    safety_dpo_loss,
    sample_anchors,
    select_preference_pairs,
)
from navsim_drivedpo.losses.targets import trajectory_distance, unified_log_target

LOG2 = math.log(2.0)


# --------------------------------------------------------------------------- sampling
def test_sampling_without_replacement_gives_distinct_anchors_and_caps_at_n():
    logits = torch.zeros(3, 50)
    logits[:, 0] = 30.0  # very peaked policy: almost all mass on anchor 0
    idx = sample_anchors(logits, 20, with_replacement=False, generator=torch.Generator().manual_seed(0))
    assert idx.shape == (3, 20) and idx.dtype == torch.long
    for row in idx:
        assert len(set(row.tolist())) == 20
    assert (idx[:, 0] == 0).all()  # the dominant anchor comes first
    all_idx = sample_anchors(logits, 80, with_replacement=False, generator=torch.Generator().manual_seed(0))
    assert all_idx.shape == (3, 50)
    assert all(sorted(r.tolist()) == list(range(50)) for r in all_idx)


def test_sampling_with_replacement_repeats_on_a_peaked_policy():
    logits = torch.zeros(2, 50)
    logits[:, 7] = 30.0
    idx = sample_anchors(logits, 20, with_replacement=True, generator=torch.Generator().manual_seed(0))
    assert idx.shape == (2, 20)
    assert (idx == 7).all()
    # K > N is allowed with replacement
    assert sample_anchors(torch.zeros(1, 4), 10, with_replacement=True).shape == (1, 10)


@pytest.mark.parametrize("with_replacement", [True, False])
def test_sampling_follows_the_policy(with_replacement):
    probs = torch.tensor([0.5, 0.3, 0.15, 0.05])
    logits = probs.log().expand(4000, 4).contiguous()
    idx = sample_anchors(logits, 1, with_replacement=with_replacement, generator=torch.Generator().manual_seed(1))
    freq = torch.bincount(idx[:, 0], minlength=4).float() / 4000
    torch.testing.assert_close(freq, probs, atol=0.03, rtol=0)


@pytest.mark.parametrize("with_replacement", [True, False])
def test_sampling_is_deterministic_with_a_seeded_generator(with_replacement):
    logits = torch.randn(4, 100, generator=torch.Generator().manual_seed(5))
    a = sample_anchors(logits, 30, with_replacement=with_replacement, generator=torch.Generator().manual_seed(42))
    b = sample_anchors(logits, 30, with_replacement=with_replacement, generator=torch.Generator().manual_seed(42))
    c = sample_anchors(logits, 30, with_replacement=with_replacement, generator=torch.Generator().manual_seed(43))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_sampling_survives_underflowing_probabilities():
    logits = torch.full((2, 10), -1e4)
    logits[:, 0] = 1e4  # float32 softmax is exactly one-hot
    idx = sample_anchors(logits, 5, with_replacement=False, generator=torch.Generator().manual_seed(0))
    assert idx[:, 0].tolist() == [0, 0] and all(len(set(r.tolist())) == 5 for r in idx)


# --------------------------------------------------------------------------- pair selection (brute force)
def _case(b=6, n=40, k=15, seed=0, make_anchors=None):
    g = torch.Generator().manual_seed(seed)
    anchors = make_anchors(n, seed=seed + 10)
    human = anchors[torch.randint(0, n, (b,), generator=g)] + 0.5 * torch.randn(b, anchors.shape[1], 3, generator=g)
    pdms = torch.rand(b, n, generator=g)
    pdms[pdms < 0.15] = 0.0
    dist = trajectory_distance(anchors, human)
    lt = unified_log_target(dist, pdms)
    sampled = torch.stack([torch.randperm(n, generator=g)[:k] for _ in range(b)])
    return anchors, human, pdms, dist, lt, sampled


def _brute_force(strategy, anchors, pdms, dist, lt, sampled, tau=0.3):
    out = []
    for b in range(sampled.shape[0]):
        cand = sampled[b].tolist()
        chosen = max(cand, key=lambda i: lt[b, i].item())
        if strategy == "vanilla":
            pool = cand
            key = lambda i: lt[b, i].item()  # noqa: E731
        else:
            pool = [i for i in cand if pdms[b, i].item() < tau]
            if strategy == "imitation":
                key = lambda i: dist[b, i].item()  # noqa: E731
            else:
                key = lambda i: float(torch.linalg.norm(anchors[i, :, :2] - anchors[chosen, :, :2]))  # noqa: E731
        rejected = min(pool, key=key) if pool else -1
        out.append((chosen, rejected, bool(pool) and rejected != chosen))
    return out


@pytest.mark.parametrize("strategy", ["imitation", "distance", "vanilla"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pair_selection_matches_brute_force(strategy, seed, make_anchors):
    anchors, human, pdms, dist, lt, sampled = _case(seed=seed, make_anchors=make_anchors)
    chosen, rejected, valid = select_preference_pairs(
        sampled, lt, pdms, rejection=strategy, tau=0.3, human_distance=dist, anchors=anchors
    )
    expected = _brute_force(strategy, anchors, pdms, dist, lt, sampled)
    assert chosen.tolist() == [e[0] for e in expected]
    assert rejected.tolist() == [e[1] for e in expected]
    assert valid.tolist() == [e[2] for e in expected]
    assert valid.any()
    if strategy != "vanilla":
        ok = rejected >= 0
        assert (pdms.gather(1, rejected[ok, None]) < 0.3).all()


def test_imitation_rejected_is_the_human_like_unsafe_anchor():
    # 1-D toy: anchors at x offsets; human at 0; anchor 1 (closest) is unsafe, anchor 0 safe but farther
    offsets = torch.tensor([2.0, 0.5, 6.0, 1.0])
    anchors = torch.zeros(4, 2, 3)
    anchors[:, :, 0] = offsets[:, None]
    human = torch.zeros(1, 2, 3)
    pdms = torch.tensor([[1.0, 0.0, 0.1, 0.9]])
    dist = trajectory_distance(anchors, human)
    lt = unified_log_target(dist, pdms)
    sampled = torch.tensor([[0, 1, 2, 3]])
    c, r, v = select_preference_pairs(sampled, lt, pdms, rejection="imitation", human_distance=dist)
    assert (c.item(), r.item(), v.item()) == (3, 1, True)  # 3: safe and closest among the safe
    c, r, v = select_preference_pairs(sampled, lt, pdms, rejection="distance", anchors=anchors)
    assert (c.item(), r.item()) == (3, 1)  # |1.0-0.5| < |1.0-6.0|
    c, r, v = select_preference_pairs(sampled, lt, pdms, rejection="vanilla")
    assert (c.item(), r.item()) == (3, 1)  # floor: PDMS 0 has the lowest target


def test_mode_rejection_rejects_the_unsafe_policy_decision_else_falls_back_to_imitation():
    # anchors 0..4 at x offsets; human at 0.  Row 0: the policy's argmax (anchor 2) is unsafe and NOT sampled ->
    # rejected = 2.  Row 1: the argmax (anchor 0) is safe -> the imitation rule (closest unsafe sampled = 1).
    # Row 2: argmax safe and nothing sampled unsafe -> masked.
    offsets = torch.tensor([0.2, 0.4, 3.0, 5.0, 8.0])
    anchors = torch.zeros(5, 2, 3)
    anchors[:, :, 0] = offsets[:, None]
    human = torch.zeros(3, 2, 3)
    pdms = torch.tensor([[1.0, 0.0, 0.1, 0.9, 0.0], [1.0, 0.0, 0.1, 0.9, 0.0], [1.0, 0.9, 0.8, 0.9, 0.0]])
    dist = trajectory_distance(anchors, human)
    lt = unified_log_target(dist, pdms)
    sampled = torch.tensor([[0, 1, 3], [0, 1, 3], [0, 1, 3]])
    mode = torch.tensor([2, 0, 0])
    c, r, v = select_preference_pairs(sampled, lt, pdms, rejection="mode", human_distance=dist, policy_mode=mode)
    assert c.tolist() == [0, 0, 0] and r.tolist() == [2, 1, -1] and v.tolist() == [True, True, False]
    c2, r2, v2 = select_preference_pairs(sampled, lt, pdms, rejection="imitation", human_distance=dist)
    assert r2.tolist() == [1, 1, -1]  # the paper's rule never pairs the unsafe decision of row 0
    with pytest.raises(ValueError, match="policy_mode: required"):
        select_preference_pairs(sampled, lt, pdms, rejection="mode", human_distance=dist)
    # through the loss: the mode is the logits' argmax; only the decision's log-prob is pushed down
    logits = torch.full((3, 5), -1.0)
    logits[0, 2] = logits[1, 0] = logits[2, 0] = 2.0
    logits.requires_grad_(True)
    res = safety_dpo_loss(
        logits, logits.detach(), anchors, human, pdms, SafetyDPOConfig(rejection="mode"), sampled=sampled
    )
    assert res.rejected.tolist() == [2, 1, -1] and res.num_pairs == 2
    res.dpo_loss.backward()
    assert logits.grad[0, 2] > 0  # gradient descent lowers the unsafe decision's logit


def test_masking_when_no_sampled_anchor_is_unsafe(make_anchors):
    anchors, human, pdms, dist, lt, sampled = _case(b=5, seed=3, make_anchors=make_anchors)
    pdms = pdms.clone()
    pdms[:3] = pdms[:3].clamp_min(0.3)  # samples 0-2: nothing below tau (tau itself is not < tau)
    pdms[3:, :] = 1.0
    pdms[3, sampled[3, 0]] = 0.0  # rows 3-4: exactly one unsafe sample (the first sampled)
    pdms[4, sampled[4, 0]] = 0.0
    lt = unified_log_target(dist, pdms)
    for strategy in ("imitation", "distance"):
        c, r, v = select_preference_pairs(sampled, lt, pdms, rejection=strategy, human_distance=dist, anchors=anchors)
        assert v.tolist() == [False, False, False, True, True]
        assert r[:3].tolist() == [-1, -1, -1]
    logits = torch.randn(5, 40, generator=torch.Generator().manual_seed(0))
    res = safety_dpo_loss(logits, logits, anchors, human, pdms, SafetyDPOConfig(num_samples=15), sampled=sampled)
    assert res.num_masked == 3 and res.num_pairs == 2
    assert res.chosen[:3].tolist() == [-1, -1, -1] and (res.chosen[3:] >= 0).all()
    assert res.rejected[3:].tolist() == sampled[3:, 0].tolist()


def test_chosen_equal_rejected_is_masked():
    anchors = torch.zeros(3, 2, 3)
    anchors[:, :, 0] = torch.tensor([0.0, 1.0, 2.0])[:, None]
    pdms = torch.tensor([[0.1, 0.1, 0.1]])  # every anchor unsafe
    dist = trajectory_distance(anchors, torch.zeros(1, 2, 3))
    lt = unified_log_target(dist, pdms)
    # only anchor 0 sampled (with replacement): chosen = rejected = 0
    sampled = torch.zeros(1, 4, dtype=torch.long)
    for strategy in ("imitation", "distance", "vanilla"):
        c, r, v = select_preference_pairs(sampled, lt, pdms, rejection=strategy, human_distance=dist, anchors=anchors)
        assert c.item() == 0 and r.item() == 0 and not v.item()
    res = safety_dpo_loss(torch.zeros(1, 3), torch.zeros(1, 3), anchors, torch.zeros(1, 2, 3), pdms, sampled=sampled)
    assert res.num_masked == 1 and res.chosen.item() == -1 and res.rejected.item() == -1
    assert res.dpo_loss.item() == 0.0 and torch.isfinite(res.loss)


# --------------------------------------------------------------------------- DPO loss
def test_dpo_loss_is_log2_at_the_reference_and_decreases_with_chosen_logprob():
    pc, pr = torch.tensor([-1.0, -3.0]), torch.tensor([-2.0, -0.5])
    loss, margin = dpo_loss(pc, pr, pc.clone(), pr.clone(), beta=0.1)
    assert loss.item() == pytest.approx(LOG2, abs=1e-7)
    assert torch.all(margin == 0)
    pc_up = pc + 0.5
    loss_up, margin_up = dpo_loss(pc_up, pr, pc, pr, beta=0.1)
    assert loss_up.item() < LOG2
    torch.testing.assert_close(margin_up, torch.full((2,), 0.05))
    assert loss_up.item() == pytest.approx(-math.log(1 / (1 + math.exp(-0.05))), rel=1e-6)
    loss_down, _ = dpo_loss(pc, pr + 0.5, pc, pr, beta=0.1)  # rejected likelier -> worse
    assert loss_down.item() > LOG2


def test_dpo_gradient_raises_chosen_and_lowers_rejected():
    logits = torch.randn(1, 6, generator=torch.Generator().manual_seed(0), requires_grad=True)
    logp = torch.log_softmax(logits, -1)
    ref = logp.detach()
    loss, _ = dpo_loss(logp[:, 2], logp[:, 4], ref[:, 2], ref[:, 4], beta=0.1)
    loss.backward()
    g = logits.grad[0]
    assert g[2] < 0 and g[4] > 0  # descent raises chosen, lowers rejected
    assert torch.allclose(g[[0, 1, 3, 5]], torch.zeros(4), atol=1e-8)  # the normaliser cancels
    assert g[2].item() == pytest.approx(-0.1 * 0.5, rel=1e-5)  # -β σ(-0) at margin 0


def test_dpo_valid_mask_and_empty_mask():
    pc = torch.tensor([0.0, 0.0, 0.0], requires_grad=True)
    pr = torch.tensor([0.0, 0.0, 0.0])
    ref = torch.tensor([0.0, 0.0, 0.0])
    valid = torch.tensor([True, False, True])
    loss, margin = dpo_loss(pc + torch.tensor([10.0, -100.0, 10.0]), pr, ref, ref, beta=0.1, valid=valid)
    expected = -math.log(1 / (1 + math.exp(-1.0)))
    assert loss.item() == pytest.approx(expected, rel=1e-6)  # the masked -100 pair is ignored
    assert margin[1].item() == 0.0
    loss0, _ = dpo_loss(pc, pr, ref, ref, valid=torch.zeros(3, dtype=torch.bool))
    assert loss0.item() == 0.0
    loss0.backward()
    assert torch.equal(pc.grad, torch.zeros(3))


# --------------------------------------------------------------------------- full loss
def _batch(make_anchors, human_near, b=4, n=64, seed=0):
    anchors = make_anchors(n, seed=seed + 20)
    human = human_near(anchors, list(range(b)), noise=0.5, seed=seed)
    g = torch.Generator().manual_seed(seed)
    pdms = torch.rand(b, n, generator=g)
    pdms[pdms < 0.2] = 0.0
    logits = torch.randn(b, n, generator=g)
    return anchors, human, pdms, logits


def test_full_loss_at_reference_policy(make_anchors, human_near):
    anchors, human, pdms, logits = _batch(make_anchors, human_near)
    logits = logits.requires_grad_()
    cfg = SafetyDPOConfig(num_samples=32)
    res = safety_dpo_loss(
        logits, logits.detach().clone(), anchors, human, pdms, cfg, generator=torch.Generator().manual_seed(0)
    )
    assert res.num_pairs > 0 and res.num_pairs + res.num_masked == 4
    assert res.dpo_loss.item() == pytest.approx(LOG2, abs=1e-6)
    assert abs(res.kl_loss.item()) < 1e-6
    assert res.reward_margin.item() == 0.0 and res.preference_accuracy.item() == 0.0
    expected_total = res.dpo_loss + cfg.kl_weight * res.kl_loss + cfg.distill_weight * res.distill_loss
    torch.testing.assert_close(res.loss, expected_total)
    res.loss.backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0
    # reported pairs are consistent with the sampled set and selection
    assert res.sampled.shape == (4, 32)
    for b in range(4):
        if res.valid[b]:
            assert res.chosen[b].item() in res.sampled[b].tolist()
            assert res.rejected[b].item() in res.sampled[b].tolist()
            assert pdms[b, res.rejected[b]].item() < 0.3
    logs = res.log_dict()
    assert set(logs) >= {"dpo/loss", "dpo/reward_margin", "dpo/preference_accuracy", "dpo/num_masked"}


def test_preference_accuracy_and_margin_after_shifting_the_policy(make_anchors, human_near):
    anchors, human, pdms, logits = _batch(make_anchors, human_near, b=6, seed=1)
    cfg = SafetyDPOConfig(num_samples=40, kl_weight=0.0, distill_weight=0.0)
    sampled = sample_anchors(logits, 40, generator=torch.Generator().manual_seed(3))
    base = safety_dpo_loss(logits, logits, anchors, human, pdms, cfg, sampled=sampled)
    valid = base.valid
    assert valid.sum() >= 3
    # raise the chosen logit by +2 on the first two valid pairs, lower it by -1 on the others
    shifted = logits.clone()
    rows = torch.nonzero(valid).flatten()
    good, bad = rows[:2], rows[2:]
    shifted[good, base.chosen[good]] += 2.0
    shifted[bad, base.chosen[bad]] -= 1.0
    res = safety_dpo_loss(shifted, logits, anchors, human, pdms, cfg, sampled=sampled)
    assert torch.equal(res.chosen, base.chosen) and torch.equal(res.rejected, base.rejected)
    n = int(valid.sum())
    assert res.preference_accuracy.item() == pytest.approx(2 / n)
    torch.testing.assert_close(res.margins[good], torch.full((2,), 0.2))
    torch.testing.assert_close(res.margins[bad], torch.full((len(bad),), -0.1))
    assert res.reward_margin.item() == pytest.approx((0.4 - 0.1 * len(bad)) / n, abs=1e-6)
    assert res.loss.item() == pytest.approx(res.dpo_loss.item())


def test_optimising_the_loss_increases_the_margin(make_anchors, human_near):
    anchors, human, pdms, logits = _batch(make_anchors, human_near, b=4, seed=2)
    ref = logits.clone()
    cfg = SafetyDPOConfig(num_samples=32)
    sampled = sample_anchors(logits, 32, generator=torch.Generator().manual_seed(0))
    param = logits.clone().requires_grad_()
    opt = torch.optim.SGD([param], lr=5.0)
    first = None
    for _ in range(20):
        res = safety_dpo_loss(param, ref, anchors, human, pdms, cfg, sampled=sampled)
        first = res if first is None else first
        opt.zero_grad()
        res.loss.backward()
        opt.step()
    final = safety_dpo_loss(param, ref, anchors, human, pdms, cfg, sampled=sampled)
    assert final.dpo_loss.item() < first.dpo_loss.item()
    assert final.reward_margin.item() > 0 and final.preference_accuracy.item() == 1.0


@pytest.mark.parametrize(
    "pdms_fn", [torch.zeros, torch.ones, lambda *s: torch.full(s, float("nan")), lambda *s: torch.full(s, -1e30)]
)
@pytest.mark.parametrize("rejection", ["imitation", "distance", "vanilla"])
def test_full_loss_finite_for_any_cache_content(pdms_fn, rejection, make_anchors, human_near):
    anchors, human, _, logits = _batch(make_anchors, human_near, b=3)
    logits = (logits * 50).requires_grad_()  # extreme logits too
    pdms = pdms_fn(3, 64)
    res = safety_dpo_loss(
        logits,
        torch.zeros(3, 64),
        anchors,
        human,
        pdms,
        SafetyDPOConfig(num_samples=16, rejection=rejection),
        generator=torch.Generator().manual_seed(0),
    )
    for v in (res.loss, res.dpo_loss, res.kl_loss, res.distill_loss, res.reward_margin):
        assert torch.isfinite(v)
    res.loss.backward()
    assert torch.isfinite(logits.grad).all()
    if rejection != "vanilla" and bool(torch.all(torch.nan_to_num(pdms, nan=0.0).clamp(0, 1) >= 0.3)):
        assert res.num_masked == 3


def test_callable_is_deterministic_with_seed_and_uses_heading_setting(make_anchors, human_near):
    anchors, human, pdms, logits = _batch(make_anchors, human_near)
    cfg = SafetyDPOConfig(num_samples=16, with_replacement=True)
    r1 = SafetyDPOLoss(anchors, cfg, seed=7)(logits, logits, human, pdms)
    r2 = SafetyDPOLoss(anchors, cfg, seed=7)(logits, logits, human, pdms)
    assert torch.equal(r1.sampled, r2.sampled) and torch.equal(r1.chosen, r2.chosen)
    assert torch.equal(r1.rejected, r2.rejected)
    torch.testing.assert_close(r1.loss, r2.loss)
    fn = SafetyDPOLoss(anchors, cfg, seed=7)
    r3, r4 = fn(logits, logits, human, pdms), fn(logits, logits, human, pdms)
    assert not torch.equal(r3.sampled, r4.sampled)  # the generator advances between calls
    # heading in the distance changes the distillation target
    cfg_h = SafetyDPOConfig(num_samples=16, distillation=DistillationConfig(use_heading=True, heading_weight=5.0))
    s = r1.sampled
    a = safety_dpo_loss(logits, logits, anchors, human, pdms, cfg, sampled=s).distill_loss
    b = safety_dpo_loss(logits, logits, anchors, human, pdms, cfg_h, sampled=s).distill_loss
    assert not torch.isclose(a, b)


def test_shape_errors_are_clear(make_anchors):
    anchors = make_anchors(10)
    with pytest.raises(ValueError, match="reference_logits"):
        safety_dpo_loss(torch.zeros(2, 10), torch.zeros(2, 9), anchors, torch.zeros(2, 8, 3), torch.zeros(2, 10))
    with pytest.raises(ValueError, match="anchors"):
        safety_dpo_loss(torch.zeros(2, 11), torch.zeros(2, 11), anchors, torch.zeros(2, 8, 3), torch.zeros(2, 11))
    with pytest.raises(ValueError, match="scores"):
        safety_dpo_loss(torch.zeros(2, 10), torch.zeros(2, 10), anchors, torch.zeros(2, 8, 3), torch.zeros(2, 9))


def test_kl_term_is_policy_to_reference_direction(make_anchors, human_near):
    anchors, human, pdms, logits = _batch(make_anchors, human_near, b=2, seed=4)
    ref = torch.randn(logits.shape, generator=torch.Generator().manual_seed(9)) * 2
    res = safety_dpo_loss(
        logits, ref, anchors, human, pdms, SafetyDPOConfig(num_samples=8), generator=torch.Generator().manual_seed(0)
    )
    lp, lr = torch.log_softmax(logits, -1), torch.log_softmax(ref, -1)
    forward = (lp.exp() * (lp - lr)).sum(-1).mean()  # KL(pi_theta || pi_ref)
    backward = (lr.exp() * (lr - lp)).sum(-1).mean()
    assert not torch.isclose(forward, backward, rtol=1e-2)
    torch.testing.assert_close(res.kl_loss, forward)
