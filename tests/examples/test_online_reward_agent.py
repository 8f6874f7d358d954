"""examples/online_reward_agent.py: scorer rewards inside the agent's compute_loss (NAVSIM's training path)."""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import numpy as np
import pytest
import torch

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "online_reward_agent.py"
SCENES_JSON = ROOT / "tests" / "fixtures" / "scenes_json"


@pytest.fixture(scope="module")
def ex():
    spec = importlib.util.spec_from_file_location("online_reward_agent_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def _json_source(names):
    """token -> MetricScene of the JSON fixture scenes (their file stems as tokens)."""
    from navsim_drivedpo.scenes.scene_json import load_scene_json

    scenes = {n: load_scene_json(str(SCENES_JSON / f"{n}.json")) for n in names}
    loads = []

    def load(token):
        loads.append(token)
        return scenes[token]

    return load, scenes, loads


def test_token_round_trip_and_refusals(ex):
    tokens = ["a1b2c3d4e5f60718", "x" * ex.TOKEN_BYTES, "ü-token"]
    batch = torch.stack([ex.encode_token(t) for t in tokens])
    assert batch.dtype == torch.uint8 and batch.shape == (3, ex.TOKEN_BYTES)
    assert ex.decode_tokens(batch) == tokens
    for bad in ("", "y" * (ex.TOKEN_BYTES + 1), "a\0b"):
        with pytest.raises(ValueError, match="scene token"):
            ex.encode_token(bad)
    with pytest.raises(ValueError, match="scene_token"):
        ex.decode_tokens(batch.float())

    class Meta:
        initial_token = "a1b2c3d4e5f60718"

    class Scene:
        scene_metadata = Meta()

    out = ex.SceneTokenTargetBuilder().compute_targets(Scene())
    assert ex.decode_tokens(out[ex.TOKEN_KEY][None]) == ["a1b2c3d4e5f60718"]


@pytest.mark.slow
@pytest.mark.parametrize("metric_set", ["v1.1", "v2"])
def test_compute_loss_rewards_are_the_scorer_and_gradient_is_reinforce(ex, metric_set):
    """The rewards are the scorer's numbers for the sampled anchors of each sample's own scene; the loss's
    gradient with respect to the log-probabilities is -(r - mean_scene r) / (B S) summed over the samples;
    each scene scorer is built once over several steps."""
    from navsim_drivedpo.scoring import score_candidates
    from navsim_drivedpo.scoring.v2 import score_candidates_v2

    names = ["straight_3lane_lead", "curved_narrow_road_dac", "objects_mid_horizon"]
    load, scenes, loads = _json_source(names)
    agent = ex.OnlineRewardAgent(load, metric_set=metric_set, samples=16, seed=3, config={"preset": "light"})
    n = agent.num_anchors
    tokens = torch.stack([ex.encode_token(t) for t in names + names[:1]])  # a scene twice in the batch
    dt = float(agent.anchor_sampling.interval_length)
    score = score_candidates if metric_set == "v1.1" else score_candidates_v2
    for _ in range(2):
        logits = torch.randn(len(tokens), n, dtype=torch.float64)
        log_probs = torch.log_softmax(logits, 1).requires_grad_(True)
        loss = agent.compute_loss({}, {ex.TOKEN_KEY: tokens}, {"log_probs": log_probs})
        loss.backward()
        idx, r = agent.last_indices.numpy(), agent.last_rewards.numpy()
        assert idx.shape == r.shape == (len(tokens), 16)
        for b, name in enumerate(names + names[:1]):
            want = score(scenes[name], agent.vocabulary[idx[b]], dt).score
            np.testing.assert_array_equal(r[b], want)
        adv = r - r.mean(axis=1, keepdims=True)
        grad = np.zeros((len(tokens), n))
        for b in range(len(tokens)):
            np.add.at(grad[b], idx[b], -adv[b] / adv.size)
        np.testing.assert_allclose(log_probs.grad.numpy(), grad, rtol=0, atol=1e-12)
        assert r.std() > 0  # the scenes give the samples different rewards
    assert sorted(loads) == sorted(names) and agent.reward_scorers.built == 3


@pytest.mark.slow
def test_the_navsim_loop_trains_the_policy_on_synthetic_scenes(ex, synthetic_suite):
    """Builders -> collate -> forward -> compute_loss -> backward: the policy's parameters get a gradient and
    change; the token target leads each sample to its own scene."""
    suite = synthetic_suite(4, 0)
    agent = ex.OnlineRewardAgent(ex.scene_folder_source(suite), samples=8, config={"preset": "light"}, lr=1e-3)
    agent.train()
    samples = ex.build_samples(agent, suite)
    assert len(samples) == 4 and set(samples[0][1]) == {ex.TOKEN_KEY}
    feats, targs = ex.collate(samples)
    before = [p.detach().clone() for p in agent.policy.parameters()]
    opt = agent.get_optimizers()
    opt.zero_grad()
    loss = agent.compute_loss(feats, targs, agent.forward(feats))
    loss.backward()
    grads = [p.grad for p in agent.policy.parameters() if p.grad is not None]
    assert grads and any(float(g.abs().sum()) > 0 for g in grads)
    opt.step()
    assert any(not torch.equal(a, p.detach()) for a, p in zip(before, agent.policy.parameters()))
    tokens = ex.decode_tokens(targs[ex.TOKEN_KEY])
    assert sorted(agent.reward_scorers.scorers) == sorted(tokens) and len(set(tokens)) == 4
    m = ex.measure_overhead(agent, (feats, targs), steps=1)
    assert set(m) == {"with_scoring", "without_scoring", "overhead", "scoring"}
    assert m["scoring"] > 0 and agent.sample_rewards.__func__ is ex.OnlineRewardAgent.sample_rewards


def test_scene_folder_source_names_a_missing_token(ex, tmp_path):
    (tmp_path / "manifest.json").write_text('{"scenes": []}')
    load = ex.scene_folder_source(str(tmp_path))
    with pytest.raises(KeyError, match="nope"):
        load("nope")


@pytest.mark.slow
def test_main_runs(ex, synthetic_suite, capsys):
    suite = synthetic_suite(4, 0)
    assert ex.main(["--scenes", suite, "--batch", "2", "--samples", "4", "--steps", "2"]) == 0
    out = capsys.readouterr().out
    assert "step 1: loss" in out and "scene scorers built: 2 for 4 scenes" in out
