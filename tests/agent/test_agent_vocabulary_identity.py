"""One vocabulary identity (anchors.vocabulary.vocabulary_hash), written into cache headers and checkpoints and
checked by every consumer: target builder, trainer, ablation's cache reuse, evaluate, load_checkpoint."""

import json
import os

import numpy as np
import pytest
import torch

from fault_injection import FAKE
from navsim_drivedpo.anchors import save_vocabulary
from navsim_drivedpo.anchors.vocabulary import (
    VOCABULARY_HASH_DEFINITION,
    VocabularyError,
    hash_matches,
    load_vocabulary,
    vocabulary_hash,
)
from navsim_drivedpo.caches import PDMSCache, build_cache
from navsim_drivedpo.caches.format import CacheError, check_anchor_array, check_cache_vocabulary, vocab_hash
from navsim_drivedpo.common.errors import VocabularyMismatchError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LIGHT_YAML = os.path.join(ROOT, "agent_configs", "drivedpo_agent_light.yaml")


@pytest.fixture(scope="module")
def two_vocabs(vocab_path, scene_dir, tmp_path_factory):
    """Vocabulary A (the agent tests' 64 anchors), B = A in reverse order (same size, same anchors), a cache of A."""
    d = tmp_path_factory.mktemp("vocab_identity")
    b = str(d / "vocab_b.npy")
    save_vocabulary(b, load_vocabulary(vocab_path)[::-1])
    cache = str(d / "cache_a")
    rep = build_cache(cache, vocab_path, scenes_dir=scene_dir, score_fn=FAKE, progress=False)
    assert rep.ok
    return vocab_path, b, cache


def test_one_definition_for_cache_agent_and_sidecar(light_agent, vocab_path):
    v = load_vocabulary(vocab_path)
    assert vocab_hash is vocabulary_hash  # caches.format's name is the same function
    h = vocabulary_hash(v)
    assert h == check_anchor_array(v).sha256 == vocabulary_hash(v.astype(np.float32))
    assert light_agent().vocabulary_sha256 == h
    assert vocabulary_hash(v, interval_s=0.1) == h
    with pytest.raises(VocabularyError, match="interval_s"):
        vocabulary_hash(v, interval_s=0.5)
    assert hash_matches(h, v) and not hash_matches(_float32_shape_hash(v), v)  # one definition, no other accepted
    assert not hash_matches(vocabulary_hash(v[::-1]), v) and not hash_matches(None, v)


def test_cache_header_records_the_one_hash(two_vocabs):
    a, _, cache = two_vocabs
    header = json.load(open(os.path.join(cache, "header.json")))
    assert header["anchors"]["sha256"] == vocabulary_hash(load_vocabulary(a))
    assert header["anchors"]["hash"] == VOCABULARY_HASH_DEFINITION


def test_cache_of_another_vocabulary_of_the_same_size_is_refused(light_agent, two_vocabs, records):
    a, b, cache = two_vocabs
    hb = vocabulary_hash(load_vocabulary(b))
    ha = PDMSCache(cache).vocab_hash
    # target builder: the agent of vocabulary B opening the cache of A
    agent_b = light_agent(vocabulary_path=b, score_source=None, pdms_cache_path=cache, loss="dpo")
    builder = agent_b.get_target_builders()[-1]
    with pytest.raises(VocabularyMismatchError) as e:
        builder.compute_targets(records[0].scene)
    msg = str(e.value)
    assert ha in msg and hb in msg and cache in msg and b in msg
    # an already-open cache handed over as the score source is checked the same way
    agent_src = light_agent(vocabulary_path=b, score_source=PDMSCache(cache), loss="dpo")
    with pytest.raises(VocabularyMismatchError):
        agent_src.get_target_builders()[-1].compute_targets(records[0].scene)
    # vocabulary A: accepted
    agent_a = light_agent(vocabulary_path=a, score_source=None, pdms_cache_path=cache, loss="dpo")
    out = agent_a.get_target_builders()[-1].compute_targets(records[0].scene)
    assert out["score_pdms"].shape == (64,)
    # ablation / generic: check_cache_vocabulary (a CacheError and a VocabularyMismatchError)
    assert check_cache_vocabulary(cache, a) == ha
    with pytest.raises(CacheError, match="built for a different anchor vocabulary") as e:
        check_cache_vocabulary(cache, b, b)
    assert isinstance(e.value, VocabularyMismatchError) and hb in str(e.value) and ha in str(e.value)
    with pytest.raises(VocabularyMismatchError):
        PDMSCache(cache).check_vocab(hb, source=b)


def test_trainer_refuses_a_cache_of_another_vocabulary(two_vocabs, scene_dir, tmp_path):
    from navsim_drivedpo.training.trainer import StageConfig, TrainConfig, train_stage

    a, b, cache = two_vocabs
    cfg = TrainConfig(
        scenes=scene_dir,
        pdms_cache=cache,
        out=str(tmp_path / "run"),
        agent=LIGHT_YAML,
        agent_overrides={"vocabulary_path": b},
        train_split=None,
        batch_size=2,
        distill=StageConfig(epochs=1),
        dpo=StageConfig(epochs=1),
        progress=False,
    )
    with pytest.raises(VocabularyMismatchError, match="pdms_cache was built for another anchor vocabulary") as e:
        train_stage(cfg, "distill")
    assert cache in str(e.value) and b in str(e.value)


def test_checkpoint_of_another_vocabulary_is_refused_by_load_and_evaluate(
    light_agent, two_vocabs, scene_dir, tmp_path, capsys
):
    from navsim_drivedpo.cli import main

    a, b, _ = two_vocabs
    p = str(tmp_path / "a.pt")
    src = light_agent(vocabulary_path=a)
    src.save_checkpoint(p)
    obj = torch.load(p, weights_only=True)
    assert obj["vocabulary_sha256"] == vocabulary_hash(load_vocabulary(a))
    assert obj["vocabulary_hash_definition"] == VOCABULARY_HASH_DEFINITION
    with pytest.raises(VocabularyMismatchError) as e:
        light_agent(vocabulary_path=b, checkpoint_path=p).initialize()
    assert p in str(e.value) and b in str(e.value) and obj["vocabulary_sha256"] in str(e.value)
    adopt = light_agent(vocabulary_path=b, checkpoint_path=p, use_checkpoint_vocabulary=True)
    adopt.initialize()
    assert adopt.vocabulary_sha256 == src.vocabulary_sha256
    # drivedpo evaluate: a usage error (exit 2) naming both files
    yaml_b = tmp_path / "agent_b.yaml"
    yaml_b.write_text(open(LIGHT_YAML).read().replace("vocabulary_path: null", f"vocabulary_path: {b}", 1))
    rc = main(
        [
            "evaluate",
            "--agent",
            str(yaml_b),
            "--checkpoint",
            p,
            "--scenes",
            scene_dir,
            "--out",
            str(tmp_path / "ev"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "another anchor vocabulary" in err and p in err and b in err
    from navsim_drivedpo.evaluation.common import load_agent
    from navsim_drivedpo.evaluation.evaluate import evaluate_agent

    with pytest.raises(VocabularyMismatchError):
        evaluate_agent(
            load_agent(LIGHT_YAML, checkpoint=p, vocabulary_path=b), scene_dir, str(tmp_path / "ev2"), verbose=False
        )


def _float32_shape_hash(vocab) -> str:
    """Another definition of a vocabulary hash (shape + float32 bytes): not the identity, never accepted."""
    import hashlib

    arr = np.ascontiguousarray(np.asarray(vocab, dtype=np.float32))
    return hashlib.sha256(("x".join(map(str, arr.shape)) + ":").encode() + arr.tobytes()).hexdigest()


def test_checkpoint_vocabulary_is_its_buffer_or_its_recorded_hash(light_agent, vocab_path, tmp_path):
    src = light_agent()
    p = str(tmp_path / "src.pt")
    src.save_checkpoint(p)
    obj = torch.load(p, weights_only=True)
    # the vocabulary buffer decides when present (the recorded hash is not consulted)
    other = dict(obj, vocabulary_sha256=_float32_shape_hash(src.vocabulary))
    torch.save(other, str(tmp_path / "other.pt"))
    light_agent(checkpoint_path=str(tmp_path / "other.pt")).initialize()
    key = "policy.anchor_tokenizer.vocabulary"
    assert key in obj["state_dict"]
    bare = dict(
        obj, state_dict={k: v for k, v in obj["state_dict"].items() if not k.endswith("anchor_tokenizer.vocabulary")}
    )
    torch.save(bare, str(tmp_path / "bare.pt"))
    light_agent(checkpoint_path=str(tmp_path / "bare.pt")).initialize()
    # without the buffer, the recorded hash must be vocabulary_hash: another definition of the same array is refused
    torch.save(dict(bare, vocabulary_sha256=_float32_shape_hash(src.vocabulary)), str(tmp_path / "f32.pt"))
    with pytest.raises(VocabularyMismatchError, match="recorded vocabulary_sha256"):
        light_agent(checkpoint_path=str(tmp_path / "f32.pt")).initialize()
    # ... but a recorded hash of another vocabulary is refused even without the buffer
    wrong = dict(bare, vocabulary_sha256=vocabulary_hash(src.vocabulary[::-1]))
    torch.save(wrong, str(tmp_path / "wrong.pt"))
    with pytest.raises(VocabularyMismatchError, match="recorded vocabulary_sha256"):
        light_agent(checkpoint_path=str(tmp_path / "wrong.pt")).initialize()
