"""The agent trains on NAVSIM v2 one-stage sub-scores: a v2 PDMS cache gives score_pdms = EPDMS."""

import pickle

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from navsim_drivedpo.agent import ScoreTargetBuilder
from navsim_drivedpo.agent.inference import scene_features
from navsim_drivedpo.anchors import load_vocabulary
from navsim_drivedpo.caches import PDMSCache, import_gtrs
from navsim_drivedpo.scoring.metric_sets import V2

N = 64


@pytest.fixture(scope="module")
def v2_cache(records, vocab_path, tmp_path_factory):
    rng = np.random.default_rng(7)
    data = {}
    for r in records:
        entry = {}
        for m, vals in V2.discrete_values.items():
            entry[V2.navsim_names[m]] = rng.choice(np.asarray(vals), N, p=None).astype(np.float32)
        entry["ego_progress"] = rng.random(N).astype(np.float32)
        data[r.metric.token] = entry
    d = tmp_path_factory.mktemp("v2cache")
    pkl = d / "v2.pkl"
    pkl.write_bytes(pickle.dumps(data))
    out = str(d / "cache")
    vocab = load_vocabulary(vocab_path)
    assert import_gtrs(str(pkl), np.asarray(vocab), out, metric_set="v2").ok
    return out


def test_v2_score_targets(records, v2_cache):
    cache = PDMSCache(v2_cache)
    b = ScoreTargetBuilder(N, source=cache, vocabulary_sha256=cache.vocab_hash)
    out = b.compute_targets(records[0].scene)
    want = {f"score_{k}" for k in V2.names} | {"score_epdms", "score_pdms"}
    assert set(out) == want and "score_c" not in out
    row = cache.get(records[0].metric.token)
    np.testing.assert_allclose(out["score_pdms"].numpy(), row["epdms"], rtol=1e-6)
    np.testing.assert_allclose(out["score_tlc"].numpy(), row["tlc"])
    # rows without the score: computed from the v2 sub-scores in the v2 formula
    bare = {k: row[k] for k in V2.names}
    out2 = ScoreTargetBuilder(N, source={records[0].metric.token: bare}).compute_targets(records[0].scene)
    np.testing.assert_allclose(out2["score_pdms"].numpy(), row["epdms"], rtol=1e-6, atol=1e-7)
    with pytest.raises(KeyError, match="'tlc'"):
        ScoreTargetBuilder(
            N, source={records[0].metric.token: {k: v for k, v in bare.items() if k != "tlc"}}
        ).compute_targets(records[0].scene)


@pytest.mark.parametrize("loss", ["distill", "dpo"])
@pytest.mark.slow
def test_distill_and_dpo_train_on_epdms(light_agent, records, v2_cache, loss):
    agent = light_agent(loss=loss, score_source=PDMSCache(v2_cache))
    items = []
    for r in records:
        targs = {}
        for b in agent.get_target_builders():
            targs.update(b.compute_targets(r.scene))
        items.append((scene_features(agent, r.scene.get_agent_input()), targs))
    features, targets = default_collate(items)
    assert "score_lk" in targets and "score_c" not in targets
    value = agent.compute_loss(features, targets, agent.forward(features))
    assert torch.isfinite(value) and value.requires_grad
    # the loss sees the EPDMS: zeroing it changes the loss
    zero = dict(targets, score_pdms=torch.zeros_like(targets["score_pdms"]))
    if loss == "distill":
        assert not torch.allclose(agent.compute_loss(features, zero, agent.forward(features)), value)


def test_score_learning_refuses_v2_scores(light_agent, records, v2_cache):
    agent = light_agent(loss="score", score_source=PDMSCache(v2_cache))
    items = []
    for r in records[:2]:
        targs = {}
        for b in agent.get_target_builders():
            targs.update(b.compute_targets(r.scene))
        items.append((scene_features(agent, r.scene.get_agent_input()), targs))
    features, targets = default_collate(items)
    with pytest.raises((KeyError, ValueError), match="'c'"):
        agent.compute_loss(features, targets, agent.forward(features))
