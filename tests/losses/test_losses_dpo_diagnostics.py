"""Held-out DPO diagnostics: preference accuracy / margin of fixed pairs, and a tiny case where DPO must learn."""

import math

import pytest
import torch

from navsim_drivedpo.losses.config import SafetyDPOConfig
from navsim_drivedpo.losses.safety_dpo import preference_diagnostics, safety_dpo_loss


def test_diagnostics_values_by_hand():
    pc = torch.tensor([-1.0, -2.0, -3.0, -1.0])
    pr = torch.tensor([-2.0, -1.0, -3.0, -9.0])
    rc = torch.tensor([-1.5, -2.0, -3.0, -1.0])
    rr = torch.tensor([-1.5, -1.5, -3.0, -1.0])
    d = preference_diagnostics(pc, pr, rc, rr, beta=0.5, valid=torch.tensor([True, True, True, False]), prefix="h_")
    # margins: 0.5*((0.5)-(-0.5)) = 0.5 ; 0.5*((0)-(0.5)) = -0.25 ; 0 (counts as not preferred)
    assert d["h_pairs"] == 3.0
    assert d["h_pref_acc"] == pytest.approx(1.0 / 3.0)
    assert d["h_margin"] == pytest.approx((0.5 - 0.25 + 0.0) / 3.0)
    assert d["h_logp_chosen"] == pytest.approx(-2.0) and d["h_logp_rejected"] == pytest.approx(-2.0)
    assert d["h_dlogp_chosen"] == pytest.approx(0.5 / 3.0) and d["h_dlogp_rejected"] == pytest.approx(0.0)
    assert d["h_logp_acc"] == pytest.approx(1.0 / 3.0)
    # no valid pair: zeros, not NaN
    z = preference_diagnostics(pc, pr, rc, rr, valid=torch.zeros(4, dtype=torch.bool))
    assert z["pairs"] == 0.0 and all(math.isfinite(v) for v in z.values())
    with pytest.raises(ValueError):
        preference_diagnostics(pc, pr, rc, rr, beta=0.0)


@pytest.mark.slow
def test_dpo_raises_heldout_accuracy_on_a_tiny_policy(make_anchors):
    """A linear policy over 16 anchors; whether a scene is 'left' or 'right' (its feature sign) decides which
    anchors are safe.  Pairs on held-out scenes are fixed at the start; training Safety DPO (default config,
    no distillation auxiliary so only DPO can move the policy) on other scenes must lift the held-out
    preference accuracy against the start policy from 0 (pi = pi_start) to > 0.5, with a positive margin."""
    torch.manual_seed(0)
    n, d = 16, 4
    anchors = make_anchors(n)
    lateral = anchors[:, -1, 1]  # final y: left (> 0) or right

    def scenes(b, seed):
        g = torch.Generator().manual_seed(seed)
        x = torch.randn(b, d, generator=g)
        side = torch.where(x[:, :1] > 0, 1.0, -1.0)  # (B, 1)
        pdms = ((lateral[None, :] * side) > 0).float() * 0.9 + 0.05  # anchors on the scene's side are safe
        human = anchors[torch.randint(0, n, (b,), generator=g)]  # the human is no help here
        return x, pdms, human

    policy = torch.nn.Linear(d, n)
    cfg = SafetyDPOConfig(
        num_samples=n // 2, rejection="vanilla", distill_weight=0.0, kl_weight=0.01, distillation={"w1": 0.0, "w2": 1.0}
    )
    xh, ph, hh = scenes(64, 1)
    with torch.no_grad():
        start = policy(xh)
        pairs = safety_dpo_loss(start, start, anchors, hh, ph, cfg, generator=torch.Generator().manual_seed(5))
    c, r, v = pairs.chosen.clamp_min(0)[:, None], pairs.rejected.clamp_min(0)[:, None], pairs.valid
    assert int(v.sum()) > 32
    ls = torch.log_softmax(start, -1)

    def heldout():
        with torch.no_grad():
            lp = torch.log_softmax(policy(xh), -1)
        return preference_diagnostics(
            lp.gather(1, c)[:, 0],
            lp.gather(1, r)[:, 0],
            ls.gather(1, c)[:, 0],
            ls.gather(1, r)[:, 0],
            beta=cfg.beta,
            valid=v,
        )

    before = heldout()
    assert before["pref_acc"] == 0.0 and before["margin"] == 0.0  # pi = pi_start by construction
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-2, weight_decay=0.01)
    gen = torch.Generator().manual_seed(3)
    for epoch in range(5):
        ref = torch.nn.Linear(d, n)
        ref.load_state_dict(policy.state_dict())  # pi_ref := pi_theta every epoch
        for step in range(10):
            x, p, h = scenes(32, 100 + 10 * epoch + step)
            res = safety_dpo_loss(policy(x), ref(x).detach(), anchors, h, p, cfg, generator=gen)
            opt.zero_grad()
            res.loss.backward()
            opt.step()
    after = heldout()
    assert after["pref_acc"] > 0.8, after
    assert after["margin"] > 0.05, after
    assert after["dlogp_chosen"] > after["dlogp_rejected"]
