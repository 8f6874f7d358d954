#!/usr/bin/env python3
"""Golden PDM-score fixtures from the REAL NAVSIM v1.1 ``pdm_score``.

For every pdm-scene/1 JSON scene, every candidate is submitted *alone* (one ``pdm_score`` call each, exactly as
NAVSIM evaluates a submission: reference + candidate as a batch of two), with ``PDMSimulator`` / ``PDMScorer``
configured as in NAVSIM's ``config/pdm_scoring/default_scoring_parameters.yaml`` (proposals 40 poses at 0.1 s,
``PDMScorerConfig()`` defaults = the yaml values).

    python dev/navsim_parity/make_fixtures.py --navsim $REF/navsim \\
        --nuplan $REF/nuplan-devkit --scenes tests/fixtures/scenes_json \\
        --candidates tests/fixtures/navsim/candidates_small.npy --interval 0.5 --out tests/fixtures/navsim/edge

Output per scene: ``<out>/<scene_name>.npz`` with float64 per-candidate arrays nc, dac, ddc, ep, ttc, c, score
(``PDMResults`` fields), progress_raw (``scorer._progress_raw[1]`` after the call), valid (bool; False where
NAVSIM raised, metrics NaN), ``candidates`` (the exact array scored), ``interval``, ``scene_sha256``, and
reference-side scalars from the same calls (ref_nc, ref_dac, ref_ddc, ref_ttc, ref_c, ref_progress_raw).
``--save-states K`` adds ``states`` = the simulated (2, 41, 11) arrays of the first K candidates.
``--compact`` writes the compact form instead (no candidates; keys nc, dac, ddc, ttc, c as uint8 codes nc*2, dac,
ddc*2, ttc, c (255 = invalid); ep, score,
progress_raw float64; ``candidates_sha256`` and optional ``vocab_sha256``).
Resumable (scenes whose npz exists are skipped) and atomic (tmp file + os.replace).
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import os
import sys
import time
from typing import Dict, List

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import navsim_from_json as nfj  # noqa: E402


def build_scoring_objects():
    """PDMSimulator + PDMScorer as NAVSIM's default_scoring_parameters.yaml instantiates them."""
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMScorer, PDMScorerConfig
    from navsim.planning.simulation.planner.pdm_planner.simulation.pdm_simulator import PDMSimulator

    proposal_sampling = TrajectorySampling(num_poses=40, interval_length=0.1)
    config = PDMScorerConfig(
        progress_weight=5.0,
        ttc_weight=5.0,
        comfortable_weight=2.0,
        driving_direction_weight=0.0,
        driving_direction_horizon=1.0,
        driving_direction_compliance_threshold=2.0,
        driving_direction_violation_threshold=6.0,
        stopped_speed_threshold=5e-03,
        progress_distance_threshold=5.0,
    )
    simulator = PDMSimulator(proposal_sampling)
    scorer = PDMScorer(proposal_sampling, config)
    assert simulator.proposal_sampling == scorer.proposal_sampling
    return simulator, scorer


def candidate_sampling(candidates: np.ndarray, interval: float):
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    sampling = TrajectorySampling(time_horizon=4, interval_length=interval)
    if candidates.ndim != 3 or candidates.shape[2] != 3 or candidates.shape[1] != sampling.num_poses:
        raise ValueError(f"candidates {candidates.shape} do not match {sampling} (need (N, {sampling.num_poses}, 3))")
    return sampling


class _StateCapture:
    """Wraps PDMSimulator.simulate_proposals to keep the last simulated (2, 41, 11) array."""

    def __init__(self, simulator):
        self.last = None
        self._orig = simulator.simulate_proposals

        def wrapped(states, initial_ego_state):
            out = self._orig(states, initial_ego_state)
            self.last = out
            return out

        simulator.simulate_proposals = wrapped


FIELDS = ["nc", "dac", "ddc", "ep", "ttc", "c", "score", "progress_raw"]


def score_scene(
    metric_cache,
    candidates: np.ndarray,
    interval: float,
    simulator,
    scorer,
    save_states: int = 0,
    progress_every: float = 30.0,
    label: str = "",
) -> Dict[str, np.ndarray]:
    from navsim.common.dataclasses import Trajectory
    from navsim.evaluate.pdm_score import pdm_score
    from navsim.planning.simulation.planner.pdm_planner.utils.pdm_enums import MultiMetricIndex, WeightedMetricIndex

    sampling = candidate_sampling(candidates, interval)
    # NAVSIM's scorer always uses get_pacifica_parameters(); a scene with other vehicle values (warned about by
    # navsim_from_json) is scored with its own values, as the simulator already does via the ego state.
    scorer._vehicle_parameters = metric_cache.ego_state.car_footprint.vehicle_parameters
    n = candidates.shape[0]
    out = {k: np.full(n, np.nan, dtype=np.float64) for k in FIELDS}
    valid = np.zeros(n, dtype=bool)
    ref = {k: np.nan for k in ["ref_nc", "ref_dac", "ref_ddc", "ref_ttc", "ref_c", "ref_progress_raw"]}
    capture = _StateCapture(simulator) if save_states else None
    states = []
    t0 = last = time.time()
    for i in range(n):
        try:
            traj = Trajectory(candidates[i], sampling)
            res = pdm_score(
                metric_cache=metric_cache,
                model_trajectory=traj,
                future_sampling=simulator.proposal_sampling,
                simulator=simulator,
                scorer=scorer,
            )
            out["nc"][i] = res.no_at_fault_collisions
            out["dac"][i] = res.drivable_area_compliance
            out["ddc"][i] = res.driving_direction_compliance
            out["ep"][i] = res.ego_progress
            out["ttc"][i] = res.time_to_collision_within_bound
            out["c"][i] = res.comfort
            out["score"][i] = res.score
            out["progress_raw"][i] = scorer._progress_raw[1]
            valid[i] = True
            if np.isnan(ref["ref_nc"]):
                ref["ref_nc"] = float(scorer._multi_metrics[MultiMetricIndex.NO_COLLISION, 0])
                ref["ref_dac"] = float(scorer._multi_metrics[MultiMetricIndex.DRIVABLE_AREA, 0])
                ref["ref_ddc"] = float(scorer._weighted_metrics[WeightedMetricIndex.DRIVING_DIRECTION, 0])
                ref["ref_ttc"] = float(scorer._weighted_metrics[WeightedMetricIndex.TTC, 0])
                ref["ref_c"] = float(scorer._weighted_metrics[WeightedMetricIndex.COMFORTABLE, 0])
                ref["ref_progress_raw"] = float(scorer._progress_raw[0])
            if capture is not None and i < save_states:
                states.append(np.array(capture.last, dtype=np.float64))
        except Exception as exc:  # NAVSIM marks such a row invalid (metrics NaN)
            print(f"  [{label}] candidate {i}: NAVSIM raised {type(exc).__name__}: {exc}", flush=True)
        now = time.time()
        if now - last >= progress_every or i == n - 1:
            rate = (i + 1) / max(now - t0, 1e-9)
            eta = (n - i - 1) / rate
            print(
                f"  [{label}] {i + 1}/{n} candidates, {rate:.1f}/s, {1000.0 / rate:.1f} ms each, eta {eta:.0f} s",
                flush=True,
            )
            last = now
    if capture is not None:
        simulator.simulate_proposals = capture._orig
    out["valid"] = valid
    out.update({k: np.float64(v) for k, v in ref.items()})
    if save_states:
        out["states"] = np.stack(states) if states else np.zeros((0, 2, 41, 11))
    out["elapsed_s"] = np.float64(time.time() - t0)
    return out


def array_sha256(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256()
    h.update(str(a.dtype).encode() + str(a.shape).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def compact(result: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """uint8 codes (nc*2, dac, ddc*2, ttc, c; 255 = invalid) + float64 ep, score, progress_raw."""
    out = {}
    for key, mult in (("nc", 2), ("dac", 1), ("ddc", 2), ("ttc", 1), ("c", 1)):
        v = result[key]
        code = np.full(v.shape, 255, dtype=np.uint8)
        ok = np.isfinite(v)
        scaled = v[ok] * mult
        assert np.all(scaled == np.round(scaled)), key
        code[ok] = np.round(scaled).astype(np.uint8)
        out[key] = code
    for key in ("ep", "score", "progress_raw"):
        out[key] = result[key].astype(np.float64)
    out["valid"] = result["valid"]
    for key in ("ref_nc", "ref_dac", "ref_ddc", "ref_ttc", "ref_c", "ref_progress_raw", "elapsed_s"):
        out[key] = result[key]
    return out


def atomic_savez(path: str, **arrays) -> None:
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


META_KEYS = ("scene_name", "scene_sha256", "interval", "candidates_sha256", "navsim_note")


def convert_compact(src_dir: str, out_dir: str, vocab_sha256=None) -> None:
    """Full fixture npz -> compact npz (no candidates, no states; uint8 codes); atomic, skips existing."""
    os.makedirs(out_dir, exist_ok=True)
    for path in sorted(glob.glob(os.path.join(src_dir, "*.npz"))):
        if path.endswith(".tmp.npz"):
            continue  # an unfinished atomic write
        dst = os.path.join(out_dir, os.path.basename(path))
        if os.path.exists(dst):
            print(f"{dst}: exists, skipped")
            continue
        z = np.load(path)
        result = {k: z[k] for k in z.files if k not in META_KEYS + ("candidates", "states")}
        arrays = compact(result)
        arrays.update({k: z[k] for k in META_KEYS if k in z.files})
        if vocab_sha256:
            arrays["vocab_sha256"] = np.array(vocab_sha256)
            assert "candidates" not in arrays
        atomic_savez(dst, **arrays)
        print(f"{path} -> {dst} ({os.path.getsize(dst)} bytes)")


def collect_scenes(specs: List[str]) -> List[str]:
    files: List[str] = []
    for spec in specs:
        if os.path.isdir(spec):
            files.extend(sorted(glob.glob(os.path.join(spec, "*.json"))))
        else:
            files.extend(sorted(glob.glob(spec)) or [spec])
    return files


def main() -> None:
    ap = argparse.ArgumentParser(description="Golden NAVSIM v1.1 pdm_score fixtures, one call per candidate.")
    ap.add_argument("--navsim", help="checkout folder that holds navsim/ (NAVSIM v1.1)")
    ap.add_argument("--nuplan", help="checkout folder that holds nuplan/ (nuplan-devkit)")
    ap.add_argument("--scenes", nargs="+", help="scene JSON files, globs or folders")
    ap.add_argument("--candidates", help=".npy (N, T, 3) in the ego rear-axle frame")
    ap.add_argument(
        "--compact-from",
        metavar="DIR",
        help="no scoring: convert the full npz files in DIR to the compact form in --out",
    )
    ap.add_argument(
        "--interval",
        type=float,
        default=None,
        choices=[0.5, 0.1],
        help="pose interval (default: 0.5 if T == 8, 0.1 if T == 40)",
    )
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--save-states",
        type=int,
        default=0,
        metavar="K",
        help="store the simulated (2, 41, 11) states of the first K candidates",
    )
    ap.add_argument("--compact", action="store_true", help="compact uint8 codes, no candidates array")
    ap.add_argument("--vocab-sha256", default=None, help="recorded in compact files (the vocabulary's sha256)")
    ap.add_argument("--limit", type=int, default=None, help="only the first N candidates (debugging)")
    args = ap.parse_args()

    if args.compact_from:
        convert_compact(args.compact_from, args.out, args.vocab_sha256)
        return
    for req in ("navsim", "nuplan", "scenes", "candidates"):
        if getattr(args, req) is None:
            ap.error(f"--{req} is required")
    nfj.setup_reference_paths(args.navsim, args.nuplan)
    candidates = np.load(args.candidates)
    if args.limit:
        candidates = candidates[: args.limit]
    interval = args.interval
    if interval is None:
        interval = {8: 0.5, 40: 0.1}.get(candidates.shape[1])
        if interval is None:
            ap.error(f"cannot infer --interval from candidates shape {candidates.shape}")
    candidates_sha = nfj.file_sha256(args.candidates)
    simulator, scorer = build_scoring_objects()
    os.makedirs(args.out, exist_ok=True)
    scenes = collect_scenes(args.scenes)
    print(f"{len(scenes)} scenes, {candidates.shape[0]} candidates {candidates.shape} at {interval} s", flush=True)
    t_all = time.time()
    for k, scene_path in enumerate(scenes):
        scene = nfj.load_scene(scene_path)
        name = scene["name"]
        out_path = os.path.join(args.out, f"{name}.npz")
        if os.path.exists(out_path):
            print(f"[{k + 1}/{len(scenes)}] {name}: exists, skipped", flush=True)
            continue
        print(f"[{k + 1}/{len(scenes)}] {name}", flush=True)
        metric_cache = nfj.build_metric_cache(scene_path)
        result = score_scene(
            metric_cache, candidates, interval, simulator, scorer, save_states=args.save_states, label=name
        )
        meta = {
            "scene_name": np.array(name),
            "scene_sha256": np.array(nfj.file_sha256(scene_path)),
            "interval": np.float64(interval),
            "candidates_sha256": np.array(candidates_sha),
            "navsim_note": np.array(
                "NAVSIM v1.1 (tags/v1.1) navsim.evaluate.pdm_score.pdm_score, one call per "
                "candidate, default_scoring_parameters"
            ),
        }
        if args.compact:
            arrays = compact(result)
            if args.vocab_sha256:
                meta["vocab_sha256"] = np.array(args.vocab_sha256)
        else:
            arrays = dict(result)
            arrays["candidates"] = np.asarray(candidates)
        arrays.update(meta)
        atomic_savez(out_path, **arrays)
        nc = result["nc"]
        print(
            f"  -> {out_path}: {result['elapsed_s']:.1f} s; NC0 {np.sum(nc == 0)} NC.5 {np.sum(nc == 0.5)} "
            f"DAC0 {np.sum(result['dac'] == 0)} TTC0 {np.sum(result['ttc'] == 0)} C0 {np.sum(result['c'] == 0)} "
            f"mean score {np.nanmean(result['score']):.4f}",
            flush=True,
        )
    print(f"done in {time.time() - t_all:.1f} s", flush=True)


if __name__ == "__main__":
    main()
