import json
import pathlib
import sys

import numpy as np
import pytest

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def viz_suite(synthetic_suite):
    d = pathlib.Path(synthetic_suite(2, seed=1))
    entries = json.loads((d / "manifest.json").read_text())["scenes"]
    return d, [str(d / e["file"]) for e in entries]


def _png(path):
    data = path.read_bytes()
    assert data[:8] == PNG and len(data) > 5000
    return data


def test_plot_scene_full(viz_suite, tmp_path):
    pytest.importorskip("matplotlib")
    from navsim_drivedpo.common.dataclasses import Trajectory, TrajectorySampling
    from navsim_drivedpo.viz import plot_scene

    _, files = viz_suite
    rng = np.random.default_rng(0)
    vocab = np.cumsum(rng.normal([1.0, 0.0, 0.0], [0.2, 0.3, 0.02], size=(64, 40, 3)), axis=1)
    probs = rng.dirichlet(np.ones(64))
    sel = Trajectory(vocab[int(np.argmax(probs))].copy(), TrajectorySampling(num_poses=40, interval_length=0.1))
    out = tmp_path / "scene.png"
    plot_scene(files[0], str(out), probabilities=probs, vocabulary=vocab, top_k=10, chosen=3, rejected=5, selected=sel)
    _png(out)
    with pytest.raises(ValueError, match="vocabulary"):
        plot_scene(files[0], str(tmp_path / "x.png"), probabilities=probs)


def test_plot_scene_cli_with_agent(viz_suite, tmp_path):
    pytest.importorskip("matplotlib")
    import argparse

    from navsim_drivedpo.cli import plot as vcli

    _, files = viz_suite
    p = argparse.ArgumentParser()
    vcli.register(p.add_subparsers())
    out = tmp_path / "cv.png"
    a = p.parse_args(
        ["plot", "scene", "--scene", files[1], "--agent", "constant_velocity", "--out", str(out), "--no-lidar"]
    )
    assert a.func(a) == 0
    _png(out)


def test_plot_training(tmp_path):
    pytest.importorskip("matplotlib")
    from navsim_drivedpo.viz import plot_training
    from navsim_drivedpo.viz.training import group_keys, read_metrics_log

    log = tmp_path / "metrics.jsonl"
    with open(log, "w") as fh:
        for s in range(30):
            fh.write(
                json.dumps(
                    {
                        "step": s,
                        "loss": 1 / (s + 1),
                        "loss_dpo": 0.3 / (s + 1),
                        "dpo_margin": 0.1 * s,
                        "pref_accuracy": min(1.0, s / 20),
                        "lr": 1e-4,
                        "tag": "x",
                        "flag": True,
                    }
                )
                + "\n"
            )
        fh.write("not json\n\n")
    series, skipped = read_metrics_log(str(log))
    assert skipped == 1 and set(series) == {"loss", "loss_dpo", "dpo_margin", "pref_accuracy", "lr"}
    g = group_keys(series)
    assert g["losses"] == ["loss", "loss_dpo"] and g["DPO margins / accuracies"] == ["dpo_margin", "pref_accuracy"]
    out = tmp_path / "train.png"
    plot_training(str(log), str(out))
    _png(out)
    empty = tmp_path / "empty.jsonl"
    empty.write_text('{"step": 1, "name": "x"}\n')
    with pytest.raises(ValueError, match="no numeric metrics"):
        plot_training(str(empty), str(tmp_path / "e.png"))


def test_plot_scores(viz_suite, tmp_path):
    pytest.importorskip("matplotlib")
    from navsim_drivedpo.evaluation import ConstantVelocityAgent, HumanAgent, evaluate_agent
    from navsim_drivedpo.viz import plot_scores

    d, _ = viz_suite
    csvs = []
    for name, agent in (("cv", ConstantVelocityAgent()), ("human", HumanAgent())):
        evaluate_agent(agent, str(d), str(tmp_path / name), verbose=False)
        csvs.append(str(tmp_path / name / "pdm_scores.csv"))
    out = tmp_path / "scores.png"
    plot_scores(csvs, str(out))
    _png(out)


def test_missing_matplotlib_message(monkeypatch):
    from navsim_drivedpo.viz import MatplotlibMissing, require_matplotlib

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(MatplotlibMissing, match=r"pip install 'navsim-drivedpo\[viz\]'"):
        require_matplotlib()


@pytest.mark.slow
def test_plot_family_sensors(synthetic_suite, tmp_path):
    pytest.importorskip("matplotlib")
    from navsim_drivedpo.viz.scene import plot_family_sensors

    out = plot_family_sensors(synthetic_suite(6, seed=0), str(tmp_path / "figs"))
    assert len(out) == 6
    for path in out.values():
        with open(path, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FileNotFoundError, match="manifest"):
        plot_family_sensors(str(tmp_path), str(tmp_path / "x"))
