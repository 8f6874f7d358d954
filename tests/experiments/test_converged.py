"""The converged-start Safety DPO protocol end to end on the ``tiny-converged`` preset (experiments/converged.py)."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest

from navsim_drivedpo.experiments.ablation_config import AblationConfig, load_config, preset
from navsim_drivedpo.experiments.converged import _job, _Plan, run_converged
from navsim_drivedpo.experiments.converged_tables import step_name
from navsim_drivedpo.experiments.paired_stats import plateau_step


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("converged") / "tiny")
    cfg = preset("tiny-converged")
    summary = run_converged(cfg, out)
    return cfg, out, summary


def _result(out, name, seed):
    with open(os.path.join(out, "runs", f"seed{seed}", name, "result.json")) as fh:
        return json.load(fh)


def _log(out, name, seed, stage):
    with open(os.path.join(out, "runs", f"seed{seed}", name, stage, "metrics.jsonl")) as fh:
        return [json.loads(x) for x in fh]


@pytest.mark.slow
def test_start_is_chosen_by_the_plateau_rule_on_val(tiny):
    cfg, out, s = tiny
    trace = [t["val"] for t in s["trace"]]
    start = int(s["start"]["step"].replace("cycle", "")) if s["start"]["step"] != "unified" else 0
    if s["start"]["capped"]:
        assert plateau_step(trace, cfg.plateau_tol) is None
        assert s["start"]["epochs"] <= cfg.max_start_epochs
    else:
        assert plateau_step(trace, cfg.plateau_tol) == start
    assert s["control"]["epochs"] == s["start"]["epochs"] + cfg.dpo_epochs
    for seed in range(cfg.seeds):  # the trace is the runs' own val PDMS
        r = _result(out, s["trace"][0]["step"], seed)
        assert r["val"]["all"]["PDMS"] == pytest.approx(s["trace"][0]["val"][seed])


@pytest.mark.slow
def test_control_and_dpo_share_the_start_and_the_schedule(tiny):
    cfg, out, s = tiny
    start, ctl = s["start"]["step"], s["control"]["step"]
    total = s["start"]["epochs"] + cfg.dpo_epochs
    for seed in range(cfg.seeds):
        c = _result(out, ctl, seed)
        assert c["epochs"] == {"distill": total, "dpo": 0, "total": total}
        start_policy = _result(out, start, seed)["policy"]
        assert c["init_policy"] == start_policy
        for v in ("dpo_vanilla", "dpo_distance", "dpo_imitation", "dpo_mode"):
            r = _result(out, v, seed)
            assert r["init_policy"] == start_policy and r["rejection"] == v[len("dpo_") :]
            assert r["epochs"] == {"distill": s["start"]["epochs"], "dpo": cfg.dpo_epochs, "total": total}
        lrs = lambda rows: [(r["step"], r["lr"]) for r in rows if "lr" in r]  # noqa: E731
        assert lrs(_log(out, ctl, seed, "distill")) == lrs(_log(out, "dpo_imitation", seed, "dpo"))


@pytest.mark.slow
def test_paired_differences_are_recomputed_from_the_per_scene_scores(tiny):
    cfg, out, s = tiny
    ctl = s["control"]["step"]
    for split in ("test", "replication"):
        rows = []
        for seed in range(cfg.seeds):
            a = pd.read_csv(os.path.join(out, "runs", f"seed{seed}", "dpo_mode", f"scores_{split}.csv"))
            b = pd.read_csv(os.path.join(out, "runs", f"seed{seed}", ctl, f"scores_{split}.csv"))
            m = a.merge(b, on="token", suffixes=("_a", "_b"))
            assert len(m) == len(a) == len(b)
            rows.append((m["PDMS_a"] - m["PDMS_b"]).to_numpy())
        p = s["paired"]["dpo_mode"][split]
        assert p["mean"] == pytest.approx(float(np.mean(rows)))
        assert p["low"] <= p["mean"] <= p["high"] and p["seeds"] == cfg.seeds
        assert set(s["paired"]["dpo_mode"][f"{split}_family"]) == set(s["families"])
    md = open(os.path.join(out, "converged.md")).read()
    for head in ("## Start rule trace", "## Paired differences vs the control", "## Power (test)", "pair-touch"):
        assert head in md


@pytest.mark.slow
def test_replication_split_is_disjoint_and_scored(tiny):
    cfg, out, s = tiny
    fams = json.load(open(os.path.join(out, "replication", "families.json")))
    assert fams["seed"] == cfg.replication_suite_seed != cfg.suite_seed
    suite = {e["token"] for e in json.load(open(os.path.join(out, "scenes", "manifest.json")))["scenes"]}
    pool = set(json.load(open(os.path.join(out, "pool_tokens.json")))["tokens"])
    assert fams["families"] and not set(fams["families"]) & (suite | pool)
    r = _result(out, "dpo_imitation", 0)
    assert r["replication"]["all"]["n"] == len(fams["families"]) and "replication" in s["splits"]


@pytest.mark.slow
def test_diagnostics_at_start_and_end(tiny):
    cfg, out, s = tiny
    for label in ("start", "control", "dpo_imitation"):
        for d in s["diagnostics"][label]:
            assert 1.0 / cfg.anchors <= d["max_prob"] <= 1.0
            assert 0.0 <= d["entropy"] <= np.log(cfg.anchors) + 1e-9
            assert d["K"] == cfg.dpo_samples
            if d["unsafe_decision_scenes"]:
                assert d["mode"]["touch"] == pytest.approx(1.0)  # the mode rule rejects every unsafe decision


@pytest.mark.slow
def test_rerun_resumes_without_training(tiny, capsys):
    cfg, out, s = tiny
    capsys.readouterr()
    again = run_converged(cfg, out)
    log = capsys.readouterr().out
    assert "started" not in log and "scenes generated" not in log
    assert again["paired"]["dpo_imitation"]["test"] == s["paired"]["dpo_imitation"]["test"]


def test_converged_config_validation():
    with pytest.raises(ValueError, match=r"AblationConfig\.variants: the converged protocol runs only"):
        AblationConfig(protocol="converged", variants=["unified", "control"])
    with pytest.raises(ValueError, match=r"AblationConfig\.variants: the converged protocol needs the control"):
        AblationConfig(protocol="converged", variants=["dpo_imitation"])
    with pytest.raises(ValueError, match=r"AblationConfig\.replication_suite_seed: must differ"):
        AblationConfig(replication_suite_seed=0, replication_suite_scenes=42)
    with pytest.raises(ValueError, match=r"AblationConfig\.protocol: must be one of"):
        AblationConfig(protocol="long")
    with pytest.raises(ValueError, match=r"AblationConfig\.max_start_epochs: must be >= distill_epochs"):
        AblationConfig(protocol="converged", variants=["control"], distill_epochs=5, max_start_epochs=4)
    p = preset("dpo-converged")
    assert p.protocol == "converged" and p.dpo_samples == p.anchors // 8 and p.seeds >= 3


def test_raising_the_cap_reuses_the_finished_chain_and_extends_it(tmp_path):
    """The preset's cap (30 epochs) over an ``--out`` of a lower cap (``--config`` with ``max_start_epochs: 10``):
    the finished steps keep their fingerprints (reused, not retrained), and a chain that still gains is continued
    instead of capped."""
    y = tmp_path / "cap.yaml"
    y.write_text("max_start_epochs: 10\n")
    old, new = load_config("dpo-converged", str(y)), load_config("dpo-converged")
    assert (old.max_start_epochs, new.max_start_epochs) == (10, 30)
    out = str(tmp_path / "out")
    for kind, c, v in (("step", 0, "control"), ("step", 2, "control"), ("dpo", 1, "dpo_imitation")):
        assert _job(old, out, kind, c, 1, v) == _job(new, out, kind, c, 1, v)
    # mean val PDMS per step (3 seeds): +0.01 per cycle, then +0.002 from cycle3 to cycle4
    val = [0.60, 0.61, 0.62, 0.63, 0.632]
    res = {(step_name(c), s): {"val": {"all": {"PDMS": val[c]}}} for c in range(3) for s in range(old.seeds)}
    assert _Plan(old).decision(res) == (1, True)  # the old cap (10 epochs = cycle1): capped, control cycle2
    assert _Plan(new).decision(res) == (None, False)  # the raised cap: not decided yet ...
    assert sorted({(k, c) for k, c, _, _ in _Plan(new).needed(res)}) == [("step", 3)]  # ... the next cycle runs
    res.update({(step_name(c), s): {"val": {"all": {"PDMS": val[c]}}} for c in (3, 4) for s in range(old.seeds)})
    assert _Plan(new).decision(res) == (3, False)  # the rule fires: start cycle3 (14 epochs), control cycle4
    assert _Plan(new).max_step == (30 - 8) // 2 + 1


def test_start_rule_cap_starts_at_the_cap_whatever_val_does(tmp_path):
    """``start_rule: cap`` (the paper's fixed 30 epochs): the rule is not consulted; the chain runs to the cap's
    control and the start is the last step within the cap. The runs are the plateau rule's (same fingerprints)."""
    y = tmp_path / "cap.yaml"
    y.write_text("start_rule: cap\nmax_start_epochs: 14\n")
    cap = load_config("dpo-converged", str(y))
    plateau = load_config("dpo-converged")
    out = str(tmp_path / "out")
    assert _job(cap, out, "step", 2, 0) == _job(plateau, out, "step", 2, 0)
    val = [0.60, 0.601, 0.602, 0.603, 0.604]  # flat from the first cycle: the plateau rule fires at step 0
    res = {(step_name(c), s): {"val": {"all": {"PDMS": val[c]}}} for c in range(2) for s in range(cap.seeds)}
    assert _Plan(plateau).decision(res) == (0, False)
    assert _Plan(cap).decision(res) == (None, False)
    assert sorted({(k, c) for k, c, _, _ in _Plan(cap).needed(res)}) == [("step", 2)]
    res.update({(step_name(c), s): {"val": {"all": {"PDMS": val[c]}}} for c in (2, 3, 4) for s in range(cap.seeds)})
    assert _Plan(cap).max_step == (14 - 8) // 2 + 1 == 4
    assert _Plan(cap).decision(res) == (3, True)  # start cycle3 = 14 epochs, control cycle4
    with pytest.raises(ValueError, match=r"AblationConfig\.start_rule: must be one of"):
        AblationConfig(start_rule="sometimes")
