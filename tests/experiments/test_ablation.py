"""The ablation protocol end to end on the ``tiny`` preset (navsim_drivedpo.experiments.ablation)."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from navsim_drivedpo.experiments.ablation import METRICS, anchor_distances, run_ablation
from navsim_drivedpo.experiments.ablation_config import PRESETS, VARIANT_NAMES, AblationConfig, load_config, preset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("ablation") / "tiny")
    cfg = preset("tiny")
    run_ablation(cfg, out)
    return cfg, out


def _result(out, variant, seed):
    with open(os.path.join(out, "runs", f"seed{seed}", variant, "result.json")) as fh:
        return json.load(fh)


@pytest.mark.slow
def test_table_has_every_variant_and_seed(tiny):
    cfg, out = tiny
    df = pd.read_csv(os.path.join(out, "ablation.csv"))
    for split in ("train", "val", "test"):
        got = set(
            map(tuple, df[(df.family == "all") & (df.split == split) & (df.seed >= 0)][["variant", "seed"]].values)
        )
        assert got == {(v, s) for v in VARIANT_NAMES for s in range(cfg.seeds)}
    refs = df[df.seed < 0]
    assert set(refs.variant) == {"pdm_closed", "human"} and set(refs.split) == {"test"}
    md = open(os.path.join(out, "ablation.md")).read()
    for v in VARIANT_NAMES:
        assert f"| {v} (" in md
    assert "PDM-Closed (privileged)" in md and "K = N / 8" in md and "weight decay" in md
    assert "cosine schedule per stage" in md and "| unsafe | val PDMS | train PDMS |" in md
    assert "## Safety DPO held-out pairs" in md
    # unsafe = share of selected anchors with PDMS < 0.3, recomputed from the per-scene scores
    sc = pd.read_csv(os.path.join(out, "runs", "seed0", "unified", "scores_test.csv"))
    got = df[(df.variant == "unified") & (df.seed == 0) & (df.split == "test") & (df.family == "all")]
    assert float(got["unsafe"].iloc[0]) == pytest.approx(float((sc["PDMS"] < 0.3).mean()))
    summ = pd.read_csv(os.path.join(out, "ablation_summary.csv"))
    assert {"PDMS_mean", "PDMS_std", "NC_mean", "seeds"} <= set(summ.columns)
    assert set(summ[summ.variant == "unified"].family) >= {"all", "narrow_curve"}


@pytest.mark.slow
def test_control_has_the_epochs_of_distill_plus_dpo(tiny):
    cfg, out = tiny
    for s in range(cfg.seeds):
        total = cfg.distill_epochs + cfg.dpo_epochs
        assert _result(out, "unified", s)["epochs"]["total"] == cfg.distill_epochs
        assert _result(out, "control", s)["epochs"] == {"distill": total, "dpo": 0, "total": total}
        for v in ("dpo_vanilla", "dpo_distance", "dpo_imitation", "dpo_mode"):
            assert _result(out, v, s)["epochs"] == {
                "distill": cfg.distill_epochs,
                "dpo": cfg.dpo_epochs,
                "total": total,
            }
        # control and DPO share the second stage: same steps, same learning rate at every step (restarted
        # schedule), and only the loss differs; the control's first loss is the distillation loss of the unified
        # policy (it starts from unified's policy.pt, not from random weights)
        log = lambda v, stage: [
            json.loads(x) for x in open(os.path.join(out, "runs", f"seed{s}", v, stage, "metrics.jsonl"))
        ]
        ctl, dpo = log("control", "distill"), log("dpo_imitation", "dpo")
        lrs = lambda rows: [(r["step"], r["lr"]) for r in rows if "lr" in r]
        assert lrs(ctl) == lrs(dpo) and len(lrs(ctl)) > 0
        assert len([r for r in ctl if r.get("epoch_end")]) == cfg.dpo_epochs
        assert ctl[0]["step"] == 1 and cfg.scheduler == "cosine"
        assert lrs(ctl)[-1][1] < 0.5 * cfg.dpo_lr  # annealed within the stage


@pytest.mark.slow
def test_supervision_weights_and_k(tiny):
    cfg, out = tiny
    want = {
        "imitation": (1.0, 0.0),
        "rule": (0.0, 1.0),
        "unified": (0.1, 1.0),
        "unified_xyth": (0.1, 1.0),
        "control": (0.1, 1.0),
        "dpo_imitation": (0.1, 1.0),
    }
    for s in range(cfg.seeds):
        for v in VARIANT_NAMES:
            r = _result(out, v, s)
            assert r["N"] == cfg.anchors and r["K"] == cfg.anchors // 8, v
            if v in want:
                assert (r["w1"], r["w2"]) == want[v], v
        for v in ("vanilla", "distance", "imitation", "mode"):
            assert _result(out, f"dpo_{v}", s)["rejection"] == v


@pytest.mark.slow
def test_vocabulary_pool_is_disjoint_from_evaluated_scenes(tiny):
    cfg, out = tiny
    pool = json.load(open(os.path.join(out, "pool_tokens.json")))
    scenes = {e["token"] for e in json.load(open(os.path.join(out, "scenes", "manifest.json")))["scenes"]}
    assert pool["n"] == cfg.pool_trajectories == len(set(pool["tokens"]))
    assert not scenes & set(pool["tokens"])
    meta = json.load(open(os.path.join(out, f"anchors_{cfg.anchors}.json")))
    assert meta["data"]["pool_seed"] == cfg.pool_seed != cfg.suite_seed
    md = open(os.path.join(out, "ablation.md")).read()
    assert "## Vocabulary coverage" in md and "| test |" in md


@pytest.mark.slow
def test_cache_lookup_evaluation_equals_evaluate_agent(tiny, tmp_path):
    from navsim_drivedpo.evaluation.common import load_agent
    from navsim_drivedpo.evaluation.evaluate import evaluate_agent
    from navsim_drivedpo.training.trainer import select_scene_files

    cfg, out = tiny
    for v in ("unified", "score"):
        r = _result(out, v, 0)
        ours = pd.read_csv(os.path.join(out, "runs", "seed0", v, "scores_test.csv")).set_index("token")
        agent = load_agent(
            cfg.agent,
            os.path.join(out, r["policy"]),
            vocabulary_path=os.path.join(out, f"anchors_{cfg.anchors}.npy"),
            trajectory_sampling=None,  # the anchor itself (40 x 0.1 s), as scored in its cache row
            **({"loss": "score"} if v == "score" else {}),
        )
        df = evaluate_agent(
            agent, select_scene_files(os.path.join(out, "scenes"), "test"), str(tmp_path / v), verbose=False
        )
        df = df[df.token != "average"].set_index("token")
        assert set(df.index) == set(ours.index)
        for m, _, col in METRICS:
            np.testing.assert_allclose(
                ours.loc[df.index, m].to_numpy(), df[col].to_numpy(float), atol=1e-4, err_msg=f"{v} {m}"
            )


@pytest.mark.slow
def test_resume_skips_complete_runs_and_reruns_a_killed_one(tiny, capsys):
    cfg, out = tiny
    res = lambda v, s: os.path.join(out, "runs", f"seed{s}", v, "result.json")
    before = {(v, s): os.stat(res(v, s)).st_mtime_ns for v in VARIANT_NAMES for s in range(cfg.seeds)}
    victim = ("dpo_imitation", cfg.seeds - 1)
    kept = json.load(open(res(*victim)))
    os.unlink(res(*victim))  # a run killed before it wrote its result
    capsys.readouterr()
    run_ablation(cfg, out)
    log = capsys.readouterr().out
    assert f"{len(before) - 1} complete runs skipped" in log
    after = {k: os.stat(res(*k)).st_mtime_ns for k in before}
    assert [k for k in before if before[k] != after[k]] == [victim]
    again = json.load(open(res(*victim)))
    assert again["epochs"] == kept["epochs"] and again["test"]["all"]["PDMS"] == pytest.approx(
        kept["test"]["all"]["PDMS"]
    )
    assert "scenes generated" not in log and "pool humans (seed" not in log  # no data stage redone


def test_anchor_distance():
    vocab = np.zeros((2, 40, 3))
    vocab[1, :, 0] = np.arange(1, 41) * 0.5  # 5 m/s straight
    human = np.zeros((1, 8, 3))
    human[0, :, 0] = (np.arange(1, 9) * 0.5) * 5.0 + 1.0  # 1 m ahead of anchor 1 at every pose
    assert anchor_distances(vocab, human)[0] == pytest.approx(1.0)


def test_config_validation_names_field_and_reason():
    with pytest.raises(ValueError, match=r"AblationConfig\.anchors: must be a multiple of dpo_sample_divisor"):
        AblationConfig(anchors=1020)
    with pytest.raises(ValueError, match=r"AblationConfig\.pool_seed: must differ from suite_seed"):
        AblationConfig(pool_seed=0, suite_seed=0)
    with pytest.raises(ValueError, match=r"AblationConfig\.variants: unknown \['distill'\]"):
        AblationConfig(variants=["distill"])
    with pytest.raises(ValueError, match=r"AblationConfig\.distill_epochs: must be an int"):
        AblationConfig(distill_epochs=2.5)
    with pytest.raises(ValueError, match=r"AblationConfig\.agent_overrides: 'vocabulary_path' is set by the protocol"):
        AblationConfig(agent_overrides={"vocabulary_path": "x.npy"})
    with pytest.raises(ValueError, match=r"unknown fields \['epochs'\]"):
        AblationConfig.from_dict({"epochs": 3})
    with pytest.raises(ValueError, match=r"--preset: unknown 'huge'"):
        load_config("huge")
    pg = preset("proving-ground")
    assert pg.anchors >= 1024 and pg.dpo_samples == pg.anchors // 8 and pg.seeds == 3
    assert set(PRESETS) >= {"tiny", "proving-ground"}


def test_cli_ablate_validates_config(tmp_path, capsys):
    from navsim_drivedpo.cli.main import main

    bad = tmp_path / "bad.yaml"
    bad.write_text("anchors: 100\n")
    assert main(["ablate", "--preset", "tiny", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "AblationConfig.anchors" in capsys.readouterr().err


def test_default_variants_leave_out_the_supplementary_run_and_all_adds_it():
    from navsim_drivedpo.experiments.ablation_config import DEFAULT_VARIANTS

    assert preset("proving-ground").variants == list(DEFAULT_VARIANTS)
    assert not {"unified_xyth", "dpo_mode"} & set(DEFAULT_VARIANTS) and "control" in DEFAULT_VARIANTS
    assert AblationConfig(variants=["all"]).variants == list(VARIANT_NAMES)
    assert AblationConfig(variants=["dpo_imitation", "unified"]).variants == ["unified", "dpo_imitation"]
    with pytest.raises(ValueError, match=r"AblationConfig\.scheduler: must be one of"):
        AblationConfig(scheduler="linear")


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads /proc")
@pytest.mark.slow
def test_run_workers_die_when_ablate_alone_is_killed(tmp_path):
    """An orphaned run worker would keep training into a run folder that the next ablate resumes."""
    import signal
    import subprocess
    import sys
    import time

    pids = tmp_path / "pids"
    code = (
        "import os, time\n"
        "from navsim_drivedpo.experiments.ablation_pool import executor\n"
        "def job(path):\n"
        "    open(path + '.' + str(os.getpid()), 'w').close()\n"
        "    time.sleep(60)\n"
        "if __name__ == '__main__':\n"
        "    ex = executor(2)\n"
        f"    fs = [ex.submit(job, {str(pids)!r}) for _ in range(2)]\n"
        "    time.sleep(120)\n"
    )
    script = tmp_path / "run.py"
    script.write_text(code)
    p = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path, start_new_session=True)
    workers: list = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(workers) < 2:
            workers = [int(f.name.rsplit(".", 1)[1]) for f in tmp_path.glob("pids.*")]
            time.sleep(0.2)
        assert len(workers) == 2, "the run workers did not start"
        os.kill(p.pid, signal.SIGKILL)  # ablate alone: its workers get no signal
        p.wait(timeout=30)

        def alive(pid):  # a zombie (exited, not yet reaped) counts as gone
            try:
                with open(f"/proc/{pid}/stat") as fh:
                    return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
            except OSError:
                return False

        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(alive(w) for w in workers):
            time.sleep(0.1)
        assert not [w for w in workers if alive(w)], "run workers outlived ablate"
    finally:
        for w in workers:
            try:
                os.kill(w, signal.SIGKILL)
            except OSError:
                pass
        if p.poll() is None:
            p.kill()
            p.wait()


def test_reference_rows_follow_references_order_not_completion_order():
    """The references' rows come in REFERENCES order whichever of their parallel jobs finished first."""
    from navsim_drivedpo.experiments.ablation_tables import REFERENCES, _rows

    m = {"all": {"n": 1, "PDMS": 0.5}}
    refs = {name: {"test": m} for name, _ in reversed(REFERENCES)}  # completion order: the last one first
    rows = _rows(preset("tiny"), {}, refs)
    assert [r["variant"] for r in rows] == [name for name, _ in REFERENCES]
