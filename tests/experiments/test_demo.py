"""`drivedpo demo` end to end at a tiny size: every step runs, results.md has a row per agent, figures exist."""

from __future__ import annotations

import json
import pathlib

import pytest

from navsim_drivedpo.experiments import demo
from navsim_drivedpo.experiments.demo import run_demo

ROOT = pathlib.Path(__file__).resolve().parents[2]
LABELS = (
    "DriveDPO (distill only)",
    "DriveDPO (+ Safety DPO)",
    demo.CONTROL_LABEL,
    "Constant velocity",
    "Human (privileged)",
    "PDM-Closed (privileged)",
)


@pytest.mark.slow
def test_demo_tiny(tmp_path):
    pytest.importorskip("matplotlib")
    out = tmp_path / "demo"
    # seed 3: the 3rd scene of a family is a test scene (generator.split_of), so 13 scenes give 12 train + 1 test
    results = run_demo(str(out), n=13, seed=3, anchors=8, distill_epochs=1, dpo_epochs=1, batch_size=8, workers=1)
    assert set(results) == set(LABELS)
    text = (out / "results.md").read_text()
    for label in LABELS:
        assert f"| {label} |" in text
    # the DPO stage against its own control: a per-scene paired difference with its interval, not two means
    assert "| Safety DPO − control (the DPO loss) |" in text and "95 % CI" in text
    ctl = out / "train" / "control" / "distill"
    assert (ctl / "policy.pt").is_file()
    rows = lambda p: [json.loads(x) for x in open(p)]  # noqa: E731
    lrs = lambda p: [(r["step"], r["lr"]) for r in rows(p) if "lr" in r]  # noqa: E731
    assert lrs(ctl / "metrics.jsonl") == lrs(out / "train" / "dpo" / "metrics.jsonl")  # the DPO stage's schedule
    figures = out / "figures"
    for name in ("training_distill.png", "training_dpo.png", "scores.png"):
        assert (figures / name).stat().st_size > 0
    assert list(figures.glob("scene_*.png"))
    assert list(figures.glob("sensors_*.png"))  # the rendered camera + LiDAR frames of each family
    assert (out / "agent_light.yaml").is_file()


def test_demo_agent_matches_shipped_light_config(tmp_path):
    """The demo's built-in agent YAML builds the same agent as the shipped drivedpo_agent_light.yaml, except the
    output sampling: the anchors' own (40 x 0.1 s) in the demo, NAVSIM's 8 x 0.5 s in the shipped YAML."""
    from navsim_drivedpo.agent.config_loading import agent_from_yaml, shipped_agent_yaml

    ours = agent_from_yaml(demo.write_light_agent_yaml(str(tmp_path / "a.yaml")))
    ref = agent_from_yaml(shipped_agent_yaml("drivedpo_agent_light"))
    assert (ours.output_sampling.num_poses, ours.output_sampling.interval_length) == (40, 0.1)
    assert (ref.output_sampling.num_poses, ref.output_sampling.interval_length) == (8, 0.5)
    assert ours.anchor_sampling == ours.output_sampling
    ref = agent_from_yaml(shipped_agent_yaml("drivedpo_agent_light"), trajectory_sampling=None)
    assert repr(ours.settings) == repr(ref.settings)
    for attr in ("model_config", "distillation_config", "safety_dpo_config"):  # score learning: in settings
        assert repr(getattr(ours, attr)) == repr(getattr(ref, attr)), attr
    simple = (int, float, str, bool, type(None))
    assert {k: v for k, v in vars(ours).items() if isinstance(v, simple)} == {
        k: v for k, v in vars(ref).items() if isinstance(v, simple)
    }


def test_cache_failure_is_reported_with_tokens(tmp_path, monkeypatch):
    """The failure path names the first failed scenes (``rep.failed`` is a {token: reason} dict)."""
    import numpy as np

    import navsim_drivedpo.caches as caches
    import navsim_drivedpo.scenes.summary as summary
    import navsim_drivedpo.synthetic.generator as generator

    class Report:
        failed = {f"tok{i}": "boom" for i in range(5)}

    out = tmp_path / "d"
    out.mkdir()
    np.save(out / "anchors_4.npy", np.zeros((4, 40, 3), np.float32))  # the vocabulary step is skipped
    monkeypatch.setattr(generator, "generate_suite", lambda *a, **k: None)
    monkeypatch.setattr(summary, "summarize", lambda *a, **k: None)
    monkeypatch.setattr(summary, "format_summary", lambda *a, **k: "")
    monkeypatch.setattr(caches, "build_cache", lambda *a, **k: Report())
    with pytest.raises(RuntimeError, match=r"5 scenes .*tok0: boom; tok1: boom; tok2: boom"):
        run_demo(str(out), n=12, anchors=4, distill_epochs=1, dpo_epochs=1, workers=1)


def test_paired_lines_pair_the_same_scenes():
    a = {"t1": 0.9, "t2": 0.5, "t3": 1.0}
    b = {"t1": 0.9, "t2": 0.4, "t3": 0.0}
    text = demo.paired_lines({"DriveDPO (+ Safety DPO)": a, demo.CONTROL_LABEL: b})
    assert "| Safety DPO − control (the DPO loss) | +0.3667 |" in text and "67% of 3" in text
    with pytest.raises(RuntimeError, match="not scored on the same test scenes"):
        demo.paired_lines({"DriveDPO (+ Safety DPO)": a, demo.CONTROL_LABEL: {"t1": 0.0}})
