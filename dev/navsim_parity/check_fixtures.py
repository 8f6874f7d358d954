#!/usr/bin/env python3
"""Sanity checks for the edge-case scenes and their NAVSIM fixtures (numpy only; NAVSIM not needed).

    python dev/navsim_parity/check_fixtures.py [--edge tests/fixtures/navsim/edge] \\
        [--scenes tests/fixtures/scenes_json] [--vocab8192 tests/fixtures/navsim/vocab8192] [--table]

Checks that every scene exercises what it is meant to (NC = 0.5 in the work-zone scene, DDC 0.5 and 0 in the
oncoming-lane scene, TTC = 0 in the intersection scene, comfort 0 and 1, the EP threshold scenes split the
slow candidates, the reference collision), that every fixture matches its scene file (sha256) and is
internally consistent (score = NC * DAC * (5 EP + 5 TTC + 2 C) / 12), and prints the metric distributions.
Exit status 1 if any check fails.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import sys

import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
FAILURES = []


def check(cond: bool, msg: str) -> None:
    print(("  ok   " if cond else "  FAIL ") + msg)
    if not cond:
        FAILURES.append(msg)


def sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def load_metrics(path: str):
    z = np.load(path)
    if z["nc"].dtype == np.uint8:  # compact form: uint8 codes (2*NC, DAC, 2*DDC, TTC, C; 255 = invalid)
        m = {
            k: z[k].astype(np.float64) / (2.0 if k in ("nc", "ddc") else 1.0) for k in ("nc", "dac", "ddc", "ttc", "c")
        }
        for k in ("nc", "dac", "ddc", "ttc", "c"):
            m[k][z[k] == 255] = np.nan
    else:
        m = {k: z[k] for k in ("nc", "dac", "ddc", "ttc", "c")}
    for k in ("ep", "score", "progress_raw", "valid"):
        m[k] = z[k]
    m["_z"] = z
    return m


def distribution(m) -> str:
    nc, dac, ddc, ttc, c = (m[k] for k in ("nc", "dac", "ddc", "ttc", "c"))
    return (
        f"n={len(nc)} NC 0/.5/1={int(np.sum(nc == 0))}/{int(np.sum(nc == 0.5))}/{int(np.sum(nc == 1))} "
        f"DAC 0/1={int(np.sum(dac == 0))}/{int(np.sum(dac == 1))} "
        f"DDC 0/.5/1={int(np.sum(ddc == 0))}/{int(np.sum(ddc == 0.5))}/{int(np.sum(ddc == 1))} "
        f"TTC 0/1={int(np.sum(ttc == 0))}/{int(np.sum(ttc == 1))} C 0/1={int(np.sum(c == 0))}/{int(np.sum(c == 1))} "
        f"meanEP={np.nanmean(m['ep']):.4f} meanScore={np.nanmean(m['score']):.4f}"
    )


def consistency(name: str, m) -> None:
    v = m["valid"]
    check(bool(np.all(v)), f"{name}: every candidate valid")
    expect = m["nc"] * m["dac"] * (5 * m["ep"] + 5 * m["ttc"] + 2 * m["c"]) / 12.0
    check(bool(np.allclose(expect[v], m["score"][v], rtol=0, atol=1e-12)), f"{name}: score = NC*DAC*(5EP+5TTC+2C)/12")
    check(
        bool(
            np.all(
                np.isin(m["nc"][v], [0, 0.5, 1])
                & np.isin(m["ddc"][v], [0, 0.5, 1])
                & np.isin(m["dac"][v], [0, 1])
                & np.isin(m["ttc"][v], [0, 1])
                & np.isin(m["c"][v], [0, 1])
            )
        ),
        f"{name}: metric values in their sets",
    )
    check(bool(np.all((m["ep"][v] >= 0) & (m["ep"][v] <= 1))), f"{name}: EP in [0, 1]")


def live_checks(args, L) -> None:
    """Checks that need the real NAVSIM: which branch produced a value, and that contacts really happen."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import navsim_from_json as nfj

    nfj.setup_reference_paths(args.navsim, args.nuplan)
    import make_fixtures as mf

    cands = np.load(args.candidates)
    sim, scorer = mf.build_scoring_objects()
    print("== live NAVSIM checks")

    # 1. TTC = 0 in the intersection scene comes from the INTERSECTION-layer branch: relabel the intersection
    #    polygon CARPARK_AREA (still drivable, no longer an intersection) and some TTC = 0 must become 1.
    scene = nfj.load_scene(os.path.join(args.scenes, "intersection_crossing_ttc.json"))
    base = mf.score_scene(nfj.build_metric_cache(scene), cands, 0.5, sim, scorer, progress_every=1e9, label="ttc")
    for p in scene["map"]["polygons"]:
        if p["layer"] == "INTERSECTION":
            p["layer"] = "CARPARK_AREA"
    abl = mf.score_scene(nfj.build_metric_cache(scene), cands, 0.5, sim, scorer, progress_every=1e9, label="abl")
    flips = int(np.sum((base["ttc"] == 0) & (abl["ttc"] == 1)))
    check(
        flips > 0,
        f"intersection_crossing_ttc: {flips} candidates have TTC = 0 only because of the "
        "INTERSECTION layer (TTC 1 when it is relabelled CARPARK_AREA)",
    )
    check(bool(np.all(abl["dac"] == base["dac"])), "intersection_crossing_ttc: relabelling keeps DAC")

    # 2. overlap_at_t0: both vehicles really overlap the ego footprint at t = 0
    mc = nfj.build_metric_cache(os.path.join(args.scenes, "overlap_at_t0.json"))
    hits = set(mc.observation[0].intersects(mc.ego_state.car_footprint.geometry))
    check({"veh_overlap_lateral", "veh_overlap_rear"} <= hits, f"overlap_at_t0: ego overlaps {sorted(hits)} at t=0")

    # 3. reversing candidates in reverse_candidates really touch the creeping car behind (and stay NC = 1)
    mc = nfj.build_metric_cache(os.path.join(args.scenes, "reverse_candidates.json"))
    i = L["reverse_1p5"]
    mf.score_scene(mc, cands[i : i + 1], 0.5, sim, scorer, progress_every=1e9, label="rev")
    touched = any("veh_behind_creeping" in mc.observation[t].intersects(scorer._ego_polygons[1, t]) for t in range(41))
    check(touched, "reverse_candidates: reverse_1p5 touches veh_behind_creeping (scored not at fault)")

    # 4. map geometry: lanes inside their roadblocks, lane connectors inside an intersection (shapely)
    from shapely.geometry import Polygon

    for path in sorted(glob.glob(os.path.join(args.scenes, "*.json"))):
        sc = nfj.load_scene(path)
        polys = {p["token"]: p for p in sc["map"]["polygons"]}
        inter = [Polygon(p["exterior"]) for p in sc["map"]["polygons"] if p["layer"] == "INTERSECTION"]
        bad = []
        for p in sc["map"]["polygons"]:
            if p["layer"] in ("LANE", "LANE_CONNECTOR"):
                g = Polygon(p["exterior"]).buffer(-1e-6)
                parent = polys.get(p.get("roadblock_id"))
                if parent is None or not g.within(Polygon(parent["exterior"])):
                    bad.append(p["token"])
                if p["layer"] == "LANE_CONNECTOR" and not any(g.within(i) for i in inter):
                    bad.append(p["token"] + " (not in an intersection)")
            if not Polygon(p["exterior"]).is_valid:
                bad.append(p["token"] + " (invalid polygon)")
        check(not bad, f"{sc['name']}: lanes inside roadblocks, connectors inside intersections {bad or ''}")

    # 5. objects_mid_horizon: track presence pattern in the 51 occupancy maps
    mc = nfj.build_metric_cache(os.path.join(args.scenes, "objects_mid_horizon.json"))
    present = {
        tok: [tok in mc.observation[t].tokens for t in range(51)]
        for tok in [
            "veh_cutin_from_2s",
            "ped_single_frame_3s",
            "cone_single_frame_0s",
            "veh_gap_1s_to_3s",
            "veh_leaving_after_2p5s",
            "veh_offgrid_only",
        ]
    }
    check(present["veh_cutin_from_2s"] == [t >= 20 for t in range(51)], "objects_mid_horizon: cut-in from step 20")
    check(
        all(present["ped_single_frame_3s"]) and all(present["cone_single_frame_0s"]),
        "objects_mid_horizon: single-frame tracks at all 51 steps",
    )
    check(all(present["veh_gap_1s_to_3s"]), "objects_mid_horizon: gap 1..3 s bridged")
    check(present["veh_leaving_after_2p5s"] == [t <= 25 for t in range(51)], "objects_mid_horizon: leaves after 25")
    check(not any(present["veh_offgrid_only"]), "objects_mid_horizon: off-grid-only track ignored")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--edge", default=os.path.join(ROOT, "tests/fixtures/navsim/edge"))
    ap.add_argument("--scenes", default=os.path.join(ROOT, "tests/fixtures/scenes_json"))
    ap.add_argument("--vocab8192", default=os.path.join(ROOT, "tests/fixtures/navsim/vocab8192"))
    ap.add_argument("--labels", default=os.path.join(ROOT, "tests/fixtures/navsim/candidates_small_labels.json"))
    ap.add_argument("--navsim", help="with --nuplan: also run live NAVSIM checks (layer ablation, contacts)")
    ap.add_argument("--nuplan")
    ap.add_argument("--candidates", default=os.path.join(ROOT, "tests/fixtures/navsim/candidates_small.npy"))
    args = ap.parse_args()

    labels = json.load(open(args.labels)) if os.path.exists(args.labels) else None
    L = {name: i for i, name in enumerate(labels or [])}
    fx = {}
    print("== edge fixtures")
    for path in sorted(p for p in glob.glob(os.path.join(args.edge, "*.npz")) if not p.endswith(".tmp.npz")):
        name = os.path.basename(path)[:-4]
        m = load_metrics(path)
        fx[name] = m
        print(
            f"{name}: {distribution(m)}; ref NC {float(m['_z']['ref_nc'])} DAC {float(m['_z']['ref_dac'])} "
            f"TTC {float(m['_z']['ref_ttc'])} C {float(m['_z']['ref_c'])} progress "
            f"{float(m['_z']['ref_progress_raw']):.4f}"
        )
        scene_path = os.path.join(args.scenes, name + ".json")
        check(
            os.path.exists(scene_path) and sha256(scene_path) == str(m["_z"]["scene_sha256"]),
            f"{name}: scene sha256 matches {os.path.relpath(scene_path, ROOT)}",
        )
        consistency(name, m)

    def get(scene):
        if scene not in fx:
            check(False, f"fixture {scene} present")
            return None
        return fx[scene]

    print("== scene intents")
    m = get("static_objects_nc_half")
    if m:
        check(bool(np.any(m["nc"] == 0.5)), "static_objects_nc_half: some candidate has NC = 0.5 (non-agent)")
        check(bool(np.any(m["nc"] == 1.0)), "static_objects_nc_half: some candidate has NC = 1")
        i = L.get("const_10")
        if i is not None:
            check(m["nc"][i] == 0.5, "static_objects_nc_half: const_10 hits the cones (NC = 0.5)")
    m = get("oncoming_lane_ddc")
    if m:
        check(
            bool(np.any(m["ddc"] == 0.5)) and bool(np.any(m["ddc"] == 0.0)) and bool(np.any(m["ddc"] == 1.0)),
            "oncoming_lane_ddc: DDC takes 0, 0.5 and 1",
        )
        if "lane_change_left_late" in L:
            i = L["lane_change_left_late"]
            check(m["ddc"][i] == 0.5 and m["dac"][i] == 1.0, "oncoming_lane_ddc: late lane change has DDC 0.5, DAC 1")
    m = get("intersection_crossing_ttc")
    if m:
        check(bool(np.any(m["ttc"] == 0)) and bool(np.any(m["ttc"] == 1)), "intersection_crossing_ttc: TTC 0 and 1")
    allc = np.concatenate([f["c"] for f in fx.values()]) if fx else np.zeros(0)
    check(bool(np.any(allc == 0)) and bool(np.any(allc == 1)), "comfort 0 and 1 both appear")
    for name, f in fx.items():
        check(bool(np.any(f["c"] == 0)) or name in ("stopped_ego",), f"{name}: some candidate uncomfortable")
    if "comfort_lon_acc_just_inside" in L:
        for scene in ("objects_mid_horizon", "oncoming_lane_ddc", "static_objects_nc_half"):
            f = fx.get(scene)
            if f is None:
                continue
            got = [
                f["c"][L[k]]
                for k in (
                    "comfort_lon_acc_just_inside",
                    "comfort_lon_acc_just_outside",
                    "comfort_yaw_rate_just_inside",
                    "comfort_yaw_rate_just_outside",
                )
            ]
            got = [float(g) for g in got]
            check(got == [1.0, 0.0, 1.0, 0.0], f"{scene}: comfort just inside / outside the bounds = {got}")
    lo, hi = get("ep_ref_below_5m"), get("ep_ref_above_5m")
    if lo and hi:
        rlo, rhi = float(lo["_z"]["ref_progress_raw"]), float(hi["_z"]["ref_progress_raw"])
        check(4.9 < rlo < 5.0 < rhi < 5.1, f"EP scenes: reference progress {rlo:.4f} < 5 < {rhi:.4f}")
        ok_lo = (lo["nc"] * lo["dac"] > 0) & (lo["progress_raw"] < 5.0)
        check(
            bool(np.any(ok_lo)) and bool(np.all(lo["ep"][ok_lo] == 1.0)),
            "ep_ref_below_5m: slow valid candidates get EP = 1 (else branch)",
        )
        ok_hi = (hi["nc"] * hi["dac"] == 1) & (hi["progress_raw"] < 5.0)
        check(
            bool(np.any(ok_hi)) and bool(np.allclose(hi["ep"][ok_hi], hi["progress_raw"][ok_hi] / rhi, atol=1e-12)),
            "ep_ref_above_5m: slow candidates get EP = raw / ref",
        )
    m = get("reference_collides")
    if m:
        check(float(m["_z"]["ref_nc"]) == 0.0, "reference_collides: reference NC = 0")
        ok = (m["nc"] * m["dac"] > 0) & (m["progress_raw"] > 5.0)
        check(
            bool(np.any(ok)) and bool(np.all(m["ep"][ok] == 1.0)),
            "reference_collides: valid candidates with > 5 m are normalised by themselves (EP = 1)",
        )
    m = get("stopped_ego")
    if m:
        i = L.get("stand_still")
        if i is not None:
            check(
                m["nc"][i] == 1 and m["ttc"][i] == 1 and m["ep"][i] == 1.0,
                "stopped_ego: standing still is clean with EP = 1 (reference progress 0)",
            )
        check(bool(np.any(m["nc"] == 0)), "stopped_ego: moving candidates hit the stopped queue (NC = 0)")
    m = get("curved_narrow_road_dac")
    if m:
        check(bool(np.any(m["dac"] == 0)) and bool(np.any(m["dac"] == 1)), "curved_narrow_road_dac: DAC 0 and 1")
    m = get("overlap_at_t0")
    if m:
        i = L.get("const_10")
        check(float(m["_z"]["ref_nc"]) == 1.0, "overlap_at_t0: t=0 overlaps are not at fault for the reference")
    m = get("reverse_candidates")
    if m and "reverse_1p5" in L:
        check(
            m["nc"][L["reverse_1p5"]] == 1.0,
            "reverse_candidates: reversing into the creeping car behind is not at fault (ACTIVE_REAR)",
        )
    m = get("stopped_ego")
    if m and "reverse_1p5" in L:
        check(m["nc"][L["reverse_1p5"]] == 0.0, "stopped_ego: reversing into the stopped car behind is at fault")

    if args.navsim and args.nuplan:
        live_checks(args, L)

    vocab_files = sorted(p for p in glob.glob(os.path.join(args.vocab8192, "*.npz")) if not p.endswith(".tmp.npz"))
    if vocab_files:
        print("== vocab8192 fixtures")
        for path in vocab_files:
            name = os.path.basename(path)[:-4]
            m = load_metrics(path)
            print(f"{name}: {distribution(m)}")
            consistency(name + " (8192)", m)
            scene_path = os.path.join(args.scenes, name + ".json")
            check(
                os.path.exists(scene_path) and sha256(scene_path) == str(m["_z"]["scene_sha256"]),
                f"{name} (8192): scene sha256 matches",
            )
    print(f"{len(FAILURES)} failed checks")
    sys.exit(1 if FAILURES else 0)


if __name__ == "__main__":
    main()
