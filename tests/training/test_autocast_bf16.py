"""Training under CPU bf16 autocast, the precision PyTorch Lightning picks for ``16-mixed`` on a CPU accelerator.

torch 2.0.1's ``nn.MultiheadAttention`` takes its native inference fast path under CPU autocast and fails there
(``expected scalar type BFloat16 but found Float``): in eval mode under ``no_grad`` (validation) and for any
module whose parameters are frozen (the DPO reference, in every stage-2 step). These tests run a training step
and a validation step of both stages, the frozen reference included, under ``torch.autocast("cpu", bf16)``.
"""

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from navsim_drivedpo.agent import DriveDPOAgent
from navsim_drivedpo.agent.inference import scene_features
from navsim_drivedpo.anchors import save_vocabulary
from navsim_drivedpo.anchors.trajectories import trajectories_from_scenes
from navsim_drivedpo.model import DriveDPOPolicy, light_config, make_synthetic_vocabulary
from navsim_drivedpo.model.attention import cpu_autocast_enabled, multihead_attention
from navsim_drivedpo.scenes.io import list_scene_files, load_scene

N_ANCHORS = 32
#: a tiny light config: every fusion stage has GPT self-attention (the layers that took the fast path)
TINY = {
    "preset": "light",
    "d_model": 16,
    "d_ffn": 32,
    "anchor_mlp_hidden": 16,
    "head_hidden": 16,
    "decoder_heads": 2,
    "lidar_width_mult": 0.0625,
    "lidar_height": 32,
    "lidar_width": 32,
    "fourier_bands": 2,
    "lidar_vert_anchors": 2,
    "lidar_horz_anchors": 2,
}


def bf16():
    return torch.autocast("cpu", dtype=torch.bfloat16)


class Scores:
    """In-memory score source (``.get(token)`` -> per-anchor sub-scores (N,)), some anchors unsafe."""

    def __init__(self, tokens, n):
        rng = np.random.default_rng(0)
        self.rows = {}
        for tok in tokens:
            nc = rng.choice([0.0, 1.0], n, p=[0.3, 0.7])
            dac, ep, ttc, c = np.ones(n), rng.random(n), rng.choice([0.0, 1.0], n), np.ones(n)
            pdms = nc * dac * (5 * ep + 5 * ttc + 2 * c) / 12
            self.rows[tok] = {"nc": nc, "dac": dac, "ddc": np.ones(n), "ep": ep, "ttc": ttc, "c": c, "pdms": pdms}

    def get(self, token):
        return self.rows[token]


@pytest.fixture(scope="module")
def data(tmp_path_factory, synthetic_suite):
    d = tmp_path_factory.mktemp("bf16")
    scenes = synthetic_suite(3, seed=21)
    records = [load_scene(p) for p in list_scene_files(scenes)]
    human = trajectories_from_scenes(scenes).trajectories
    rng = np.random.default_rng(5)
    extra = human[rng.integers(0, len(human), N_ANCHORS - len(human))]
    t = np.arange(1, human.shape[1] + 1)[None, :, None] / human.shape[1]
    extra = extra + rng.normal(size=(len(extra), 1, 3)) * t * np.array([6.0, 2.0, 0.05])
    vocab = str(d / "vocab.npy")
    save_vocabulary(vocab, np.concatenate([human, extra]))
    return records, vocab, Scores([r.metric.token for r in records], N_ANCHORS)


def _batch(agent, records):
    items = []
    for r in records:
        targets = {}
        for b in agent.get_target_builders():
            targets.update(b.compute_targets(r.scene))
        items.append((scene_features(agent, r.scene.get_agent_input()), targets))
    return default_collate(items)


def _finite(x):
    return bool(torch.isfinite(x.float()).all())


def test_cpu_autocast_state_is_read():
    assert not cpu_autocast_enabled()
    with bf16():
        assert cpu_autocast_enabled()
    assert not cpu_autocast_enabled()


@pytest.mark.parametrize("batch_first", [True, False])
def test_attention_under_bf16_matches_float32(batch_first):
    """Eval mode, no grad: float32 calls are the module's own; the bf16 result is the same function."""
    torch.manual_seed(0)
    mha = torch.nn.MultiheadAttention(16, 2, batch_first=batch_first).eval()
    x = torch.randn(3, 5, 16)
    mem = torch.randn(3, 7, 16) if batch_first else torch.randn(7, 5, 16)
    with torch.no_grad():
        for q, kv in ((x, x), (x, mem)):
            ref = mha(q, kv, kv, need_weights=False)[0]
            assert torch.equal(multihead_attention(mha, q, kv, kv)[0], ref)  # outside autocast: untouched
            with bf16():
                out = multihead_attention(mha, q, kv, kv)[0]
            assert out.shape == ref.shape and _finite(out)
            assert torch.allclose(out.float(), ref, rtol=0.05, atol=0.05), (out.float() - ref).abs().max()


@pytest.mark.parametrize("self_attention", [False, True])
def test_policy_eval_under_bf16(self_attention):
    """The backbone's GPT blocks and the decoder (with and without self-attention) in eval mode."""
    torch.manual_seed(0)
    cfg = light_config(
        num_anchors=16, decoder_self_attention=self_attention, **{k: v for k, v in TINY.items() if k != "preset"}
    )
    policy = DriveDPOPolicy(cfg, make_synthetic_vocabulary(16, 8, 0.5, seed=1)).eval()
    feats = {"lidar_feature": torch.rand(2, cfg.lidar_channels, 32, 32), "status_feature": torch.randn(2, 8)}
    with torch.no_grad():
        ref = policy(feats)["log_probs"]
        with bf16():
            out = policy(feats)["log_probs"]
    assert _finite(out) and torch.allclose(out.float().exp(), ref.exp(), atol=0.05)


@pytest.mark.parametrize("loss", ["distill", "dpo"])
@pytest.mark.slow
def test_training_and_validation_step_under_bf16(data, loss):
    """Stage 1 (distill) and stage 2 (dpo, with its frozen reference in eval mode): one optimiser step in train
    mode, then a validation step (eval mode, no grad), both under CPU bf16 autocast, as Lightning runs them."""
    records, vocab, scores = data
    torch.manual_seed(0)
    agent = DriveDPOAgent(config=dict(TINY), vocabulary_path=vocab, score_source=scores, loss=loss)
    if loss == "dpo":
        ref = agent.objective.reference
        assert ref is not None and not ref.training and not any(p.requires_grad for p in ref.parameters())
    features, targets = _batch(agent, records)
    opt = agent.get_optimizers()
    before = [p.detach().clone() for p in agent.trainable_parameters()]

    agent.train()
    with bf16():
        loss_value = agent.compute_loss(features, targets, agent.forward(features))
    assert loss_value.dim() == 0 and _finite(loss_value)
    opt.zero_grad()
    loss_value.backward()
    grads = [p.grad for p in agent.trainable_parameters() if p.grad is not None]
    assert grads and all(_finite(g) for g in grads)
    opt.step()
    assert any(not torch.equal(b, p.detach()) for b, p in zip(before, agent.trainable_parameters()))

    agent.eval()
    with torch.no_grad(), bf16():
        predictions = agent.forward(features)
        val = agent.compute_loss(features, targets, predictions)
    assert _finite(val) and _finite(predictions["log_probs"])
    assert predictions["trajectory"].shape[0] == len(records)
    if loss == "dpo":
        assert agent.last_dpo_pairs is not None
