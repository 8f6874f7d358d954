"""``make demo`` / ``drivedpo demo``: the whole pipeline on the embedded default, end to end.

scenes (seeded synthetic suite) -> anchor vocabulary (k-means of the train split's human trajectories)
-> per-anchor PDMS cache (our scorer) -> unified policy distillation -> Safety DPO, and its equal-compute
control (the same second stage from the same distilled policy with the distillation loss) -> evaluation of the
checkpoints and the baselines on the test split -> results table (``results.md``) with the DPO stage's per-scene
paired difference against its control and a bootstrap 95 % interval over the test scenes (one seed), and figures
(``figures/``). Every number in the table is measured in this run. Rerunning reuses finished steps
(scenes, vocabulary, cache, trained policies) and recomputes the evaluation.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Dict, List, Optional

from ..scoring.metric_sets import SCORE_COLUMN
from ..scoring.metric_sets import V1_1 as _MS

#: the agent the demo trains: the shipped drivedpo_agent_light.yaml (every other key there is the DriveDPOAgent
#: default; tests/experiments/test_demo.py checks that the two build the same agent) except the output sampling:
#: the demo's trajectories are the anchors themselves (40 poses at 0.1 s), so its test-split PDMS is the score of
#: the selected anchor, while the shipped YAML outputs NAVSIM's 8 poses at 0.5 s. Written into the output folder,
#: so the demo needs no source checkout.
LIGHT_AGENT_CONFIG = {
    "_target_": "navsim_drivedpo.agent.DriveDPOAgent",
    "_convert_": "all",
    "config": {"preset": "light", "use_camera": True},
    "trajectory_sampling": None,
}
#: (NAVSIM CSV column, table label) of the demo table: the PDMS inputs and the PDMS (scoring.metric_sets)
COLUMNS = tuple((_MS.navsim_names[m], _MS.short_name(m)) for m in _MS.reported) + (
    (SCORE_COLUMN, _MS.short_name(SCORE_COLUMN)),
)


def _step(msg: str) -> float:
    print(f"\n== {msg}", flush=True)
    return time.perf_counter()


def run_demo(
    out: str = "demo_output",
    n: int = 400,
    seed: int = 0,
    anchors: int = 256,
    distill_epochs: int = 30,
    dpo_epochs: int = 10,
    batch_size: int = 16,
    workers: int = 2,
    agent: Optional[str] = None,
) -> Dict[str, Dict[str, float]]:
    """The whole pipeline into ``out``; ``agent`` is an agent YAML (default: :data:`LIGHT_AGENT_CONFIG`,
    written to ``out/agent_light.yaml``). Returns {agent label: {column: value}}."""
    t_all = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    scenes = os.path.join(out, "scenes")
    timings: Dict[str, float] = {}  # step -> wall seconds, in step order (the results' "Timings" line)
    if agent is None:
        agent = write_light_agent_yaml(os.path.join(out, "agent_light.yaml"))
    vocab, cache = _data(out, scenes, n, seed, anchors, workers, timings)
    train_out = os.path.join(out, "train")
    policies = _train(
        train_out, out, scenes, cache, vocab, agent, seed, batch_size, distill_epochs, dpo_epochs, timings
    )
    results, per_scene, csvs = _evaluate(out, scenes, vocab, agent, policies, timings)

    t = _step("6/6 results and figures")
    table = results_table(results)
    print(table)
    paired = paired_lines(per_scene)
    print(paired)
    figures = os.path.join(out, "figures")
    made = _figures(figures, scenes, train_out, csvs, policies["dpo"], vocab, agent)
    timings["figures"] = time.perf_counter() - t
    total = time.perf_counter() - t_all
    with open(os.path.join(out, "results.md"), "w") as fh:
        fh.write(f"# DriveDPO demo ({n} synthetic scenes, seed {seed}, {anchors} anchors)\n\n{table}\n\n{paired}\n\n")
        fh.write("Timings [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()) + f", total {total:.1f}\n\n")
        fh.write("Figures: " + ", ".join(os.path.relpath(p, out) for p in made) + "\n")
    print(f"\nresults: {os.path.join(out, 'results.md')}; figures: {figures}/ ({len(made)} files); total {total:.0f} s")
    return results


def _data(out: str, scenes: str, n: int, seed: int, anchors: int, workers: int, timings: Dict[str, float]):
    """Steps 1-3: the scenes, the vocabulary (k-means of the train split's humans), the per-anchor PDMS cache;
    returns (vocabulary path, cache folder)."""
    from ..anchors.build import build_vocabulary, write_vocabulary
    from ..anchors.trajectories import trajectories_from_scenes
    from ..caches import build_cache
    from ..scenes.summary import format_summary, summarize
    from ..synthetic.generator import generate_suite

    t = _step(f"1/6 synthetic scenario suite: {n} scenes, seed {seed} -> {scenes}")
    generate_suite(scenes, n, seed)
    print(format_summary(summarize(scenes)))
    timings["scenes"] = time.perf_counter() - t

    vocab = os.path.join(out, f"anchors_{anchors}.npy")
    t = _step(f"2/6 anchor vocabulary: k-means ({anchors}) of the train split's human trajectories -> {vocab}")
    if not os.path.exists(vocab):
        trajs = trajectories_from_scenes(os.path.join(scenes, "train"))
        if len(trajs.trajectories) < anchors:
            raise ValueError(
                f"--anchors {anchors}: the train split has only {len(trajs.trajectories)} human "
                "trajectories; "
                f"use more scenes (--n) or fewer anchors"
            )
        build = build_vocabulary(trajs.trajectories, anchors, seed=seed)
        write_vocabulary(
            vocab, build, {"command": "drivedpo demo", "seed": seed, "data": f"{scenes}/train", "n": anchors}
        )
    timings["anchors"] = time.perf_counter() - t

    cache = os.path.join(out, "pdms_cache")
    t = _step(f"3/6 per-anchor PDMS cache: every anchor of every scene, our scorer, {workers} workers -> {cache}")
    rep = build_cache(cache, vocab, scenes_dir=scenes, workers=workers, progress=True)
    if rep.failed:
        failed = rep.failed  # {token: reason}
        first = "; ".join(f"{tok}: {why}" for tok, why in list(failed.items())[:3])
        raise RuntimeError(f"cache build failed on {len(failed)} scenes (first: {first}); see {cache}")
    timings["cache"] = time.perf_counter() - t
    return vocab, cache


def _train(
    train_out, out, scenes, cache, vocab, agent, seed, batch_size, distill_epochs, dpo_epochs, timings
) -> Dict[str, str]:
    """Step 4: unified distillation, Safety DPO and its control (a finished stage is reused); returns
    {'distill' | 'dpo' | 'control': policy path}."""
    from ..training.trainer import StageConfig, TrainConfig, train

    cfg = TrainConfig(
        scenes=scenes,
        pdms_cache=cache,
        out=train_out,
        agent=agent,
        agent_overrides={"vocabulary_path": vocab},
        train_split="train",
        seed=seed,
        batch_size=batch_size,
        distill=StageConfig(epochs=distill_epochs),
        dpo=StageConfig(epochs=dpo_epochs),
    )
    with open(os.path.join(out, "train_config.json"), "w") as fh:
        json.dump({k: (vars(v) if hasattr(v, "__dict__") else v) for k, v in vars(cfg).items()}, fh, indent=1)
    t = _step(
        f"4/6 training (light config): {distill_epochs} epochs unified distillation, "
        f"then {dpo_epochs} epochs Safety DPO and, as its control, {dpo_epochs} more epochs of distillation"
    )
    policies = {}
    for stage in ("distill", "dpo"):
        p = os.path.join(train_out, stage, "policy.pt")
        policies[stage] = p if os.path.exists(p) else train(cfg, [stage], resume=True)[stage]
    timings["train"] = time.perf_counter() - t
    t = time.perf_counter()
    # the control: the DPO stage's settings (epochs, lr, schedule, BatchNorm frozen, data order) and start, with
    # the distillation loss; so "+ Safety DPO" vs it measures the DPO loss, not the extra epochs
    ctl_cfg = dataclasses.replace(
        cfg,
        out=os.path.join(train_out, "control"),
        distill=dataclasses.replace(cfg.dpo, init_from=policies["distill"], freeze_batchnorm=True),
    )
    p = os.path.join(ctl_cfg.out, "distill", "policy.pt")
    policies["control"] = p if os.path.exists(p) else train(ctl_cfg, ["distill"], resume=True)["distill"]
    timings["train_control"] = time.perf_counter() - t
    return policies


def _evaluate(out, scenes, vocab, agent, policies, timings):
    """Step 5: every checkpoint and baseline on the test split; returns ({label: {column: value}},
    {label: {token: PDMS}}, the per-agent CSV paths)."""
    from ..evaluation.common import load_agent
    from ..evaluation.evaluate import evaluate_agent

    t = _step("5/6 evaluation on the test split (our PDM scorer; NAVSIM run_pdm_score columns)")
    results: Dict[str, Dict[str, float]] = {}
    per_scene: Dict[str, Dict[str, float]] = {}
    csvs: List[str] = []
    agents = [
        ("DriveDPO (distill only)", agent, policies["distill"]),
        ("DriveDPO (+ Safety DPO)", agent, policies["dpo"]),
        (CONTROL_LABEL, agent, policies["control"]),
        ("Constant velocity", "constant_velocity", None),
        ("Human (privileged)", "human", None),
        ("PDM-Closed (privileged)", "pdm_closed", None),
    ]
    for label, spec, ckpt in agents:
        kw = {"vocabulary_path": vocab} if ckpt else {}
        try:
            evaluated = load_agent(spec, ckpt, **kw)
        except Exception as e:  # an optional baseline that is not installed
            print(f"  {label}: skipped ({e})")
            continue
        name = (
            spec
            if not ckpt
            else ("control" if ckpt == policies["control"] else os.path.basename(os.path.dirname(ckpt)))
        )
        d = os.path.join(out, "eval", name)
        df = evaluate_agent(evaluated, scenes, d, split="test", verbose=False)
        avg = df[df["token"] == "average"].iloc[0]
        results[label] = {short: float(avg[col]) for col, short in COLUMNS}
        results[label]["failed"] = int((~df.loc[df["token"] != "average", "valid"]).sum())
        per_scene[label] = dict(
            zip(df.loc[df["token"] != "average", "token"], df.loc[df["token"] != "average", "score"])
        )
        csvs.append(df.attrs["csv_path"])
    timings["evaluate"] = time.perf_counter() - t
    return results, per_scene, csvs


#: the control's row: the DPO stage's settings and start, the distillation loss
CONTROL_LABEL = "DriveDPO (control: + distillation)"
#: (label, variant, reference) of the paired differences printed under the table
PAIRED = (
    ("Safety DPO − control (the DPO loss)", "DriveDPO (+ Safety DPO)", CONTROL_LABEL),
    ("Safety DPO − distill only (the DPO stage)", "DriveDPO (+ Safety DPO)", "DriveDPO (distill only)"),
    ("control − distill only (the extra epochs)", CONTROL_LABEL, "DriveDPO (distill only)"),
)


def paired_lines(per_scene: Dict[str, Dict[str, float]]) -> str:
    """Per-scene paired PDMS differences of the same test scenes (one seed): mean and bootstrap 95 % interval
    over scenes (experiments/paired_stats.py), and the share of scenes whose score changed."""
    import numpy as np

    from .paired_stats import summarize_pairs

    lines = ["| paired difference (test scenes, 1 seed) | mean PDMS | 95 % CI (bootstrap over scenes) | changed |"]
    lines.append("|---|---:|---|---:|")
    for label, a, b in PAIRED:
        if a not in per_scene or b not in per_scene:
            continue
        toks = sorted(per_scene[a])
        if sorted(per_scene[b]) != toks or not toks:
            raise RuntimeError(f"demo: {a} and {b} were not scored on the same test scenes")
        d = np.array([[float(per_scene[a][k]) - float(per_scene[b][k]) for k in toks]])
        p = summarize_pairs(d)
        sig = " (excludes 0)" if p.significant else ""
        lines.append(
            f"| {label} | {p.mean:+.4f} | [{p.low:+.4f}, {p.high:+.4f}]{sig} | {p.changed:.0%} of {p.scenes} |"
        )
    return "\n".join(lines)


def write_light_agent_yaml(path: str) -> str:
    """Write :data:`LIGHT_AGENT_CONFIG` as an agent YAML to ``path``; returns ``path``."""
    import yaml

    with open(path, "w") as fh:
        yaml.safe_dump(LIGHT_AGENT_CONFIG, fh, sort_keys=False)
    return path


def results_table(results: Dict[str, Dict[str, float]]) -> str:
    cols = [s for _, s in COLUMNS]
    lines = ["| agent (test split) | " + " | ".join(cols) + " | failed |", "|---|" + "---:|" * (len(cols) + 1)]
    for label, r in results.items():
        lines.append(f"| {label} | " + " | ".join(f"{r[c]:.3f}" for c in cols) + f" | {r['failed']} |")
    return "\n".join(lines)


def _figures(
    figures: str, scenes: str, train_out: str, csvs: List[str], policy: str, vocab: str, agent_yaml: str
) -> List[str]:
    made: List[str] = []
    try:
        from ..viz import plot_scores, plot_training
    except Exception as e:  # matplotlib is the optional `viz` extra
        print(f"  figures skipped: {e}")
        return made
    os.makedirs(figures, exist_ok=True)
    for stage in ("distill", "dpo"):
        log = os.path.join(train_out, stage, "metrics.jsonl")
        if os.path.exists(log):
            made.append(plot_training(log, os.path.join(figures, f"training_{stage}.png"), title=f"{stage} losses"))
    if csvs:
        made.append(plot_scores(csvs, os.path.join(figures, "scores.png"), title="PDM score breakdown (test split)"))
    made += _scene_figures(figures, scenes, policy, vocab, agent_yaml)
    from ..viz.scene import plot_family_sensors

    made += list(plot_family_sensors(scenes, figures).values())  # rendered cameras + LiDAR, one per family
    return made


def _scene_figures(figures: str, scenes: str, policy: str, vocab: str, agent_yaml: str) -> List[str]:
    from ..agent.config_loading import agent_from_yaml
    from ..agent.inference import policy_outputs
    from ..scenes.io import MANIFEST_NAME, load_scene
    from ..viz import plot_scene

    with open(os.path.join(scenes, MANIFEST_NAME)) as fh:
        entries = [e for e in json.load(fh)["scenes"] if e["split"] == "test"]
    agent = agent_from_yaml(agent_yaml, checkpoint_path=policy, vocabulary_path=vocab)
    agent.initialize()
    agent.eval()
    made, seen = [], set()
    for e in entries:
        if e["family"] in seen:
            continue
        seen.add(e["family"])
        rec = load_scene(os.path.join(scenes, e["file"]))
        po = policy_outputs(agent, rec.scene.get_agent_input())
        probs, sel = po.probabilities, agent.vocabulary[po.index]
        made.append(
            plot_scene(
                rec,
                os.path.join(figures, f"scene_{e['family']}.png"),
                probabilities=probs,
                vocabulary=agent.vocabulary,
                selected=sel,
                title=f"{e['family']} ({e['token']})",
            )
        )
    return made
