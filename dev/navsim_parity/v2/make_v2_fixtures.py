#!/usr/bin/env python3
"""Golden EPDMS fixtures from the REAL NAVSIM v2.2 (one stage, non-reactive log-replay traffic).

Every candidate is submitted alone: ``navsim.evaluate.pdm_score.pdm_score`` with ``PDMSimulator``,
``PDMScorer(PDMScorerConfig(...))`` as ``config/pdm_scoring/scorer/pdm_scorer.yaml`` (human_penalty_filter True)
and ``LogReplayTrafficAgents`` (``traffic_agents_policy.non_reactive``), as ``run_pdm_score_one_stage.py`` runs
them. When the scene has a previous frame, EC is NAVSIM's own ``SceneAggregator._compute_two_frame_comfort`` on
the candidate's simulated states and the previous frame's; the final score mirrors ``compute_final_scores`` of
``run_pdm_score_one_stage.py`` (not importable without hydra / torch): EC or, when absent, EC and its weight 0.

    python dev/navsim_parity/v2/make_v2_fixtures.py --navsim $REF_V2/navsim \\
        --nuplan $REF_V2/nuplan-devkit --scenes tests/fixtures/navsim_v2/scenes \\
        --candidates tests/fixtures/navsim/candidates_small.npy --interval 0.5 --out tests/fixtures/navsim_v2/edge

Output ``<out>/<scene>.npz``: float64 per candidate nc dac ddc tlc ep ttc lk hc ec score (score = NAVSIM's
final ``score`` column; ec NaN without a previous frame), pdm_score (the scorer's own 14-weight score, before
the filter's metric resets), progress_raw (``scorer._progress_raw[1]`` of the reference + candidate call),
``u_*`` the same metrics with human_penalty_filter off (``--unfiltered``), ``human_*`` the human trajectory's
own metrics (as pdm_score's filter branch computes them), valid, candidates, interval, scene_sha256,
candidates_sha256, elapsed_s.
``--sample N``: N rows of the candidate file (``anchor_rows``). ``--compact``: no candidates array, uint8 codes
for the discrete metrics (2x for nc / ddc, 255 invalid).
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import os
import sys
import time
from typing import Dict

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import navsim_v2_from_json as nv2  # noqa: E402

METRICS = {
    "nc": "no_at_fault_collisions",
    "dac": "drivable_area_compliance",
    "ddc": "driving_direction_compliance",
    "tlc": "traffic_light_compliance",
    "ep": "ego_progress",
    "ttc": "time_to_collision_within_bound",
    "lk": "lane_keeping",
    "hc": "history_comfort",
}
DISCRETE = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec")


def build_objects(human_filter: bool):
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMScorer, PDMScorerConfig
    from navsim.planning.simulation.planner.pdm_planner.simulation.pdm_simulator import PDMSimulator
    from navsim.traffic_agents_policies.log_replay_traffic_agents import LogReplayTrafficAgents

    sampling = TrajectorySampling(num_poses=40, interval_length=0.1)
    config = PDMScorerConfig(
        progress_weight=5.0,
        ttc_weight=5.0,
        lane_keeping_weight=2.0,
        history_comfort_weight=2.0,
        two_frame_extended_comfort_weight=2.0,
        driving_direction_horizon=1.0,
        driving_direction_compliance_threshold=2.0,
        driving_direction_violation_threshold=6.0,
        stopped_speed_threshold=5e-03,
        future_collision_horizon_window=1.0,
        progress_distance_threshold=5.0,
        lane_keeping_deviation_limit=0.5,
        lane_keeping_horizon_window=2.0,
        human_penalty_filter=True if human_filter else None,
    )
    simulator = PDMSimulator(sampling)
    scorer = PDMScorer(sampling, config)
    policy = LogReplayTrafficAgents(sampling)
    return sampling, simulator, scorer, policy


def human_metrics(mc, sampling, simulator, scorer, policy) -> Dict[str, float]:
    """The human trajectory's own PDMResults, computed exactly as pdm_score's filter branch does."""
    from navsim.evaluate.pdm_score import get_trajectory_as_array, transform_trajectory

    if mc.human_trajectory is None:
        return {}
    ht = transform_trajectory(mc.human_trajectory, mc.ego_state)
    hs = get_trajectory_as_array(ht, sampling, mc.ego_state.time_point)
    sim = simulator.simulate_proposals(hs[None, ...], mc.ego_state)
    tracks = policy.simulate_environment(sim[0], mc)
    res = scorer.score_proposals(
        sim, mc.observation, mc.centerline, mc.route_lane_ids, mc.drivable_area_map, mc.map_parameters, tracks
    )[0]
    out = {k: float(res[v].iloc[0]) for k, v in METRICS.items()}
    out["progress_raw"] = float(scorer._progress_raw[0])
    return out


def two_frame_ec(cur_states, cur_time_us, prev_time_us, prev_states, sampling) -> float:
    import pandas as pd
    from navsim.planning.simulation.planner.pdm_planner.scoring.scene_aggregator import SceneAggregator

    df = pd.DataFrame(
        {
            "token": ["now", "prev"],
            "start_time": [cur_time_us * 1e-6, prev_time_us * 1e-6],
            "ego_simulated_states": [cur_states, prev_states],
        }
    ).set_index("token")
    agg = SceneAggregator(now_frame="now", previous_frame="prev", score_df=df, proposal_sampling=sampling)
    return float(agg._compute_two_frame_comfort("now", "prev"))


def final_score(row, ec: float) -> float:
    """``run_pdm_score_one_stage.compute_final_scores`` for one row (same array operations)."""
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_enums import WeightedMetricIndex

    wm = np.stack([np.asarray(row["weighted_metrics"], dtype=np.float64)])
    wa = np.stack([np.asarray(row["weighted_metrics_array"], dtype=np.float64)])
    two = np.array([ec])
    mask = np.isnan(two)
    idx = WeightedMetricIndex.TWO_FRAME_EXTENDED_COMFORT
    wm[mask, idx] = 0.0
    wa[mask, idx] = 0.0
    wm[~mask, idx] = two[~mask]
    total = wa.sum(axis=1)
    total[total == 0.0] = np.nan
    return float(
        np.array([row["multiplicative_metrics_prod"]], dtype=np.float64)[0] * ((wm * wa).sum(axis=1) / total)[0]
    )


#: the per-candidate columns of every v2 fixture (make_v2_fixtures.py, v2_reactive/make_reactive_fixtures.py)
ROW_COLUMNS = list(METRICS) + ["ec", "score", "pdm_score", "progress_raw"]


def capture_progress(scorer, captured: Dict) -> object:
    """Wrap ``scorer.score_proposals`` so that ``captured["progress_raw"]`` keeps the raw progress of a (reference,
    candidate) call; returns the original method (to put back)."""
    orig_score = scorer.score_proposals

    def _capture(*args, **kwargs):
        res = orig_score(*args, **kwargs)
        if scorer._num_proposals == 2:
            captured["progress_raw"] = float(scorer._progress_raw[1])
        return res

    scorer.score_proposals = _capture
    return orig_score


def fill_candidate_row(cols: Dict[str, np.ndarray], i: int, mc, scene, prev, trajectory, objects, captured) -> None:
    """Candidate ``i``'s :data:`ROW_COLUMNS` into ``cols``: NAVSIM's ``pdm_score`` with ``objects`` (sampling,
    simulator, scorer, traffic policy), EC against the previous frame ``prev`` (NaN without one), the final score
    and the captured raw progress, each written as soon as it is known (a failing step leaves the rest NaN)."""
    from navsim.evaluate.pdm_score import pdm_score

    sampling, simulator, scorer, policy = objects
    row, sim_states = pdm_score(mc, trajectory, sampling, simulator, scorer, policy)
    progress_raw = captured.get("progress_raw", np.nan)
    for k, v in METRICS.items():
        cols[k][i] = float(row[v].iloc[0])
    ec = np.nan
    if prev is not None:
        ec = two_frame_ec(sim_states, int(scene["ego"]["time_us"]), prev[0], prev[1], sampling)
    cols["ec"][i] = ec
    cols["score"][i] = final_score(row.iloc[0], ec)
    cols["pdm_score"][i] = float(row["pdm_score"].iloc[0])
    cols["progress_raw"][i] = progress_raw


def score_scene(path: str, candidates: np.ndarray, interval: float, unfiltered: bool) -> Dict[str, np.ndarray]:
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.common.dataclasses import Trajectory

    scene = nv2.load_scene(path)
    mc = nv2.build_metric_cache_v2(path)
    prev = nv2.previous_frame(scene)
    cand_sampling = TrajectorySampling(time_horizon=4, interval_length=interval)
    assert candidates.shape[1] == cand_sampling.num_poses, (candidates.shape, cand_sampling)
    runs = [("", True)] + ([("u_", False)] if unfiltered else [])
    out: Dict[str, np.ndarray] = {}
    t0 = time.time()
    for prefix, hf in runs:
        objects = build_objects(hf)
        sampling, simulator, scorer, policy = objects
        captured: Dict = {}
        orig_score = capture_progress(scorer, captured)
        N = len(candidates)
        cols = {k: np.full(N, np.nan) for k in ROW_COLUMNS}
        valid = np.zeros(N, dtype=bool)
        for i in range(N):
            try:
                traj = Trajectory(poses=candidates[i], trajectory_sampling=cand_sampling)
                captured.clear()
                fill_candidate_row(cols, i, mc, scene, prev, traj, objects, captured)
                valid[i] = True
            except Exception as e:  # recorded as invalid, as NAVSIM's script does
                print(f"  {os.path.basename(path)} candidate {i}: {type(e).__name__}: {e}", file=sys.stderr)
        for k, v in cols.items():
            out[prefix + k] = v
        out[prefix + "valid"] = valid
        scorer.score_proposals = orig_score
        if prefix == "":
            hm = human_metrics(mc, sampling, simulator, scorer, policy)
            for k, v in hm.items():
                out["human_" + k] = np.float64(v)
    out["elapsed_s"] = np.float64(time.time() - t0)
    return out


def add_fixture_args(ap: argparse.ArgumentParser, sample_help: str, limit_help: str = None) -> None:
    """The options every v2 scene-fixture maker takes (reference checkouts, scenes, candidates, output)."""
    ap.add_argument("--navsim", required=True)
    ap.add_argument("--nuplan", required=True)
    ap.add_argument("--scenes", nargs="+", required=True, help="JSON files or folders")
    ap.add_argument("--candidates", required=True)
    ap.add_argument("--interval", type=float, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--limit", type=int, default=0, help=limit_help)
    ap.add_argument("--sample", type=int, default=0, help=sample_help)
    ap.add_argument("--seed", type=int, default=20251215)


def scene_paths(scenes) -> list:
    """The JSON scenes of ``--scenes`` (files, or every ``*.json`` of a folder, sorted)."""
    paths = []
    for s in scenes:
        paths += sorted(glob.glob(os.path.join(s, "*.json"))) if os.path.isdir(s) else [s]
    return paths


def load_candidates(a):
    """(candidates float64 (N, T, 3), sampled rows or None, candidates sha256) of ``--candidates`` / ``--sample``
    (``default_rng(--seed)``, sorted) / ``--limit``."""
    cands = np.load(a.candidates).astype(np.float64)
    rows = None
    if a.sample:
        rows = np.sort(np.random.default_rng(a.seed).choice(len(cands), a.sample, replace=False))
        cands = cands[rows]
    if a.limit:
        cands = cands[: a.limit]
    return cands, rows, hashlib.sha256(np.ascontiguousarray(cands).tobytes()).hexdigest()


def write_scene_fixtures(a, paths, n: int, cand_sha: str, score, finish) -> None:
    """``<out>/<scene>.npz`` of every scene not written yet: ``score(path)``'s arrays, the interval, the scene's and
    the candidates' sha256, then ``finish(res)`` (the maker's own members); written atomically."""
    os.makedirs(a.out, exist_ok=True)
    for p in paths:
        name = os.path.basename(p)[:-5]
        dst = os.path.join(a.out, name + ".npz")
        if os.path.exists(dst):
            print(f"skip {name} (exists)")
            continue
        res = score(p)
        res["interval"] = np.float64(a.interval)
        res["scene_sha256"] = np.array(nv2.file_sha256(p))
        res["scene_name"] = np.array(name)
        res["candidates_sha256"] = np.array(cand_sha)
        finish(res)
        tmp = dst + ".tmp.npz"
        np.savez_compressed(tmp, **res)
        os.replace(tmp, dst)
        print(f"{name}: {n} candidates, {float(res['elapsed_s']):.1f} s, valid {int(res['valid'].sum())}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fixture_args(
        ap,
        sample_help="score N rows drawn with numpy default_rng(--seed), sorted (anchor_rows)",
        limit_help="score only the first N candidates (tests of the tool)",
    )
    ap.add_argument("--unfiltered", action="store_true", help="also score with human_penalty_filter off (u_*)")
    ap.add_argument("--compact", action="store_true")
    ap.add_argument("--vocab-sha256", default="")
    a = ap.parse_args()
    nv2.setup_reference_paths(a.navsim, a.nuplan)
    import warnings

    warnings.filterwarnings("ignore")
    paths = scene_paths(a.scenes)
    cands, rows, cand_sha = load_candidates(a)

    def finish(res):
        if rows is not None:
            res["anchor_rows"] = rows.astype(np.int64)
        if a.compact:
            for k in list(res):
                base = k[2:] if k.startswith("u_") else k
                if base in DISCRETE and res[k].ndim == 1:
                    scale = 2.0 if base in ("nc", "ddc") else 1.0
                    v = res[k]
                    res[k] = np.where(np.isnan(v), 255, np.round(v * scale)).astype(np.uint8)
            res["vocab_sha256"] = np.array(a.vocab_sha256)
        else:
            res["candidates"] = cands

    write_scene_fixtures(
        a, paths, len(cands), cand_sha, lambda p: score_scene(p, cands, a.interval, a.unfiltered), finish
    )


if __name__ == "__main__":
    main()
