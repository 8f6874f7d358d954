"""Trainer: both stages run and log every loss part; a killed run resumes to the identical result."""

import json
import os

import numpy as np
import pytest
import torch

from navsim_drivedpo.anchors.vocabulary import shipped_vocabulary_path
from navsim_drivedpo.caches import build_cache
from navsim_drivedpo.training.trainer import StageConfig, TrainConfig, build_dataset, train, train_stage

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
AGENT_YAML = os.path.join(ROOT, "agent_configs", "drivedpo_agent_light.yaml")


@pytest.fixture(scope="module")
def setup(tmp_path_factory, synthetic_suite):
    d = tmp_path_factory.mktemp("train")
    scenes = synthetic_suite(14, seed=3)
    vocab = np.load(shipped_vocabulary_path())[::4]  # 64 anchors
    anchors = str(d / "anchors.npy")
    np.save(anchors, vocab)
    cache = str(d / "cache")
    rep = build_cache(cache, anchors, scenes_dir=scenes, workers=1, progress=False)
    assert not rep.failed
    return d, scenes, anchors, cache


def _cfg(setup, out, **kw):
    d, scenes, anchors, cache = setup
    return TrainConfig(
        scenes=scenes,
        pdms_cache=cache,
        out=str(out),
        agent=AGENT_YAML,
        agent_overrides={"vocabulary_path": anchors},
        train_split=None,
        batch_size=4,
        max_scenes=8,
        distill=StageConfig(epochs=2),
        dpo=StageConfig(epochs=1),
        progress=False,
        **kw,
    )


def _lines(path):
    with open(path) as fh:
        return [json.loads(x) for x in fh]


@pytest.mark.slow
def test_both_stages_log_every_loss_part(setup, tmp_path):
    cfg = _cfg(setup, tmp_path / "run")
    out = train(cfg)
    assert os.path.exists(out["distill"]) and os.path.exists(out["dpo"])
    dl = [r for r in _lines(tmp_path / "run" / "distill" / "metrics.jsonl") if not r.get("epoch_end")]
    assert len(dl) == 4 and all(np.isfinite(r["distill/loss"]) for r in dl)
    pl = [r for r in _lines(tmp_path / "run" / "dpo" / "metrics.jsonl") if not r.get("epoch_end")]
    for key in (
        "dpo/dpo_loss",
        "dpo/kl_loss",
        "dpo/distill_loss",
        "dpo/reward_margin",
        "dpo/preference_accuracy",
        "dpo/num_masked",
    ):
        assert all(key in r for r in pl), key
    pairs = _lines(tmp_path / "run" / "dpo" / "dpo_pairs.jsonl")
    assert len(pairs) == len(pl)
    for r in pairs:
        assert len(r["tokens"]) == len(r["chosen"]) == len(r["rejected"]) == len(r["margin"])
        assert all(c == -1 or 0 <= c < 64 for c in r["chosen"] + r["rejected"])
    # training state is loadable with weights_only=True and holds optimizer, scheduler, RNG, reference policy
    st = torch.load(tmp_path / "run" / "dpo" / "state_last.pt", weights_only=True)
    assert {"optimizer", "scheduler", "rng", "agent", "config"} <= set(st)
    assert any(k.startswith("reference_policy.") for k in st["agent"])


@pytest.mark.slow
def test_killed_run_resumes_to_identical_weights(setup, tmp_path):
    ds = build_dataset(_cfg(setup, tmp_path / "x"))
    full = train_stage(_cfg(setup, tmp_path / "full"), "distill", dataset=ds)
    cfg = _cfg(setup, tmp_path / "killed")
    assert train_stage(cfg, "distill", dataset=ds, stop_after_steps=3) == ""  # dies inside epoch 2
    assert not os.path.exists(tmp_path / "killed" / "distill" / "policy.pt")
    resumed = train_stage(cfg, "distill", dataset=ds, resume=True)
    a = torch.load(full, weights_only=True)["state_dict"]
    b = torch.load(resumed, weights_only=True)["state_dict"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    la = _lines(tmp_path / "full" / "distill" / "metrics.jsonl")
    lb = _lines(tmp_path / "killed" / "distill" / "metrics.jsonl")
    strip = lambda rs: [{k: v for k, v in r.items() if k != "seconds"} for r in rs]
    assert strip(la) == strip(lb)


@pytest.mark.slow
def test_a_truncated_state_last_falls_back_to_the_epoch_state_beside_it(setup, tmp_path, capsys):
    ds = build_dataset(_cfg(setup, tmp_path / "x"))
    full = train_stage(_cfg(setup, tmp_path / "full"), "distill", dataset=ds)
    cfg = _cfg(setup, tmp_path / "cut")
    assert train_stage(cfg, "distill", dataset=ds, stop_after_steps=3) == ""  # dies inside epoch 2
    d = tmp_path / "cut" / "distill"
    last = d / "state_last.pt"
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 3])  # damaged outside our atomic writes (disk, copy)
    resumed = train_stage(cfg, "distill", dataset=ds, resume=True)
    assert "resuming from" in capsys.readouterr().out
    a = torch.load(full, weights_only=True)["state_dict"]
    b = torch.load(resumed, weights_only=True)["state_dict"]
    for k in a:
        assert torch.equal(a[k], b[k]), k  # the epoch-1 state is the same state: the run ends identical
    # the resumed run writes its states to state_last.pt again (not into the epoch file it resumed from)
    final = torch.load(last, weights_only=True)
    assert int(final["epoch"]) == cfg.distill.epochs - 1
    epochs = sorted(int(f.name[len("state_epoch") : -3]) for f in d.glob("state_epoch*.pt"))
    assert epochs == [cfg.distill.epochs - 1, cfg.distill.epochs]
    for f in d.glob("state_epoch*.pt"):
        assert int(torch.load(f, weights_only=True)["epoch"]) + 1 == int(f.name[len("state_epoch") : -3])
    # state_last.pt deleted outright: resumed from the epoch state too, not retrained from scratch
    cfg3 = _cfg(setup, tmp_path / "gone")
    assert train_stage(cfg3, "distill", dataset=ds, stop_after_steps=3) == ""
    (tmp_path / "gone" / "distill" / "state_last.pt").unlink()
    again = train_stage(cfg3, "distill", dataset=ds, resume=True)
    assert "resuming from" in capsys.readouterr().out
    c = torch.load(again, weights_only=True)["state_dict"]
    assert all(torch.equal(a[k], c[k]) for k in a)
    # nothing loadable: one clear error naming the files, no traceback of torch's zip reader
    cfg2 = _cfg(setup, tmp_path / "none")
    assert train_stage(cfg2, "distill", dataset=ds, stop_after_steps=3) == ""
    for f in (tmp_path / "none" / "distill").glob("state_*.pt"):
        f.write_bytes(b"\0" * 64)
    with pytest.raises(ValueError, match=r"no training state loads.*state_last\.pt.*state_epoch001\.pt"):
        train_stage(cfg2, "distill", dataset=ds, resume=True)


def test_bad_config_is_refused(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("scenes: a\nout: b\n")
    with pytest.raises(ValueError, match="pdms_cache"):
        TrainConfig.load(str(p))
    p.write_text("scenes: a\nout: b\npdms_cache: c\nbogus: 1\n")
    with pytest.raises(ValueError, match="unknown fields"):
        TrainConfig.load(str(p))


def test_dpo_needs_the_distillation_policy(setup, tmp_path):
    with pytest.raises(ValueError, match="distillation policy"):
        train_stage(_cfg(setup, tmp_path / "nodistill"), "dpo")


def test_new_fields_are_validated(tmp_path):
    base = {"scenes": "a", "out": "b", "pdms_cache": "c"}
    cfg = TrainConfig.from_dict(base)
    assert cfg.heldout_split == "val" and cfg.heldout_max_scenes is None and cfg.dpo.freeze_batchnorm is None
    for bad, match in (
        ({"heldout_split": "train"}, "heldout_split"),
        ({"heldout_split": ""}, "heldout_split"),
        ({"heldout_max_scenes": 0}, "heldout_max_scenes"),
        ({"dpo": {"weight_decay": -1.0}}, "weight_decay"),
        ({"distill": {"freeze_batchnorm": "yes"}}, "freeze_batchnorm"),
        ({"dpo": {"bogus": 1}}, "unknown keys"),
    ):
        with pytest.raises(ValueError, match=match):
            TrainConfig.from_dict({**base, **bad})
    assert (
        TrainConfig.from_dict({**base, "heldout_split": None, "dpo": {"freeze_batchnorm": False}}).dpo.freeze_batchnorm
        is False
    )


def test_dataset_keeps_images_uint8_until_batching():
    from navsim_drivedpo.training.dataset import SceneDataset, collate

    class Cam:
        def compute_features(self, ai):
            return {"camera_feature": torch.full((3, 2, 4), 0.5), "lidar_feature": torch.full((1, 2, 2), 0.3)}

    class Targ:
        def compute_targets(self, scene):
            return {"trajectory": torch.zeros(8, 3)}

    ds = SceneDataset.__new__(SceneDataset)  # the builders without scene files
    from navsim_drivedpo.training import dataset as tr

    ds.items = [
        ({k: tr._compact(k, v) for k, v in Cam().compute_features(None).items()}, Targ().compute_targets(None))
    ] * 2
    ds.tokens = ["a", "b"]
    assert (
        ds.items[0][0]["camera_feature"].dtype == torch.uint8 and ds.items[0][0]["lidar_feature"].dtype == torch.float32
    )
    feats, _ = collate(ds, np.array([0, 1]))
    assert feats["camera_feature"].dtype == torch.float32 and feats["camera_feature"].shape == (2, 3, 2, 4)
    assert torch.allclose(feats["camera_feature"], torch.full((2, 3, 2, 4), 0.5), atol=0.5 / 255)
    assert ds[0][0]["camera_feature"].dtype == torch.float32


@pytest.mark.slow
def test_heldout_dpo_diagnostics_are_logged_and_move(setup, tmp_path):
    """Fixed held-out pairs: logged at step 0 (margin 0 vs the stage-start policy by construction) and at every
    epoch end; DPO (here with a large lr and no distillation auxiliary, so only DPO moves the policy) must lift
    the held-out preference accuracy above 0.5 with a positive margin."""
    from navsim_drivedpo.training.trainer import HeldoutPairs

    ds = build_dataset(_cfg(setup, tmp_path / "x"))
    cfg = _cfg(setup, tmp_path / "run")
    cfg.distill, cfg.dpo = StageConfig(epochs=1), StageConfig(epochs=4, lr=1e-3)
    # K = N: every anchor is sampled, so the training pairs are the held-out pairs (the same scenes) and DPO
    # optimises exactly what is measured; a wrong sign, a reference sharing the policy's weights, a refresh every
    # step or gradients cut from log pi_theta would leave the accuracy at 0 (margin exactly 0) or push it below 0.5
    cfg.agent_overrides = {**cfg.agent_overrides, "safety_dpo": {"distill_weight": 0.0, "num_samples": 64, "beta": 0.1}}
    train_stage(cfg, "distill", dataset=ds)
    train_stage(cfg, "dpo", dataset=ds, heldout_dataset=ds)
    rows = _lines(tmp_path / "run" / "dpo" / "metrics.jsonl")
    held = [r for r in rows if r.get("heldout")]
    assert [r["epoch"] for r in held] == [-1, 0, 1, 2, 3] and held[0]["step"] == 0
    for key in (
        "heldout_pref_acc",
        "heldout_margin",
        "heldout_logp_chosen",
        "heldout_logp_rejected",
        "heldout_pairs",
        "heldout_ref_pref_acc",
        "heldout_ref_margin",
    ):
        assert all(key in r and np.isfinite(r[key]) for r in held), key
    assert held[0]["heldout_margin"] == 0.0 and held[0]["heldout_pref_acc"] == 0.0 and held[0]["heldout_pairs"] > 0
    assert held[-1]["heldout_pref_acc"] > 0.5, held[-1]
    assert held[-1]["heldout_margin"] > 0.0, held[-1]
    assert held[-1]["heldout_dlogp_chosen"] > held[-1]["heldout_dlogp_rejected"]
    steps = [r for r in rows if "dpo/preference_accuracy" in r]
    assert steps and all("dpo/reward_margin" in r for r in steps)
    assert isinstance(HeldoutPairs, type)
