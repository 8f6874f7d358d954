"""PDM-Closed against the real NAVSIM v1.1 PDMClosedPlanner (fixtures from
dev/navsim_parity/make_pdm_closed_fixtures.py; numbers only, no NAVSIM needed here)."""

import dataclasses
import glob
import hashlib
import json
import os
import sys

import numpy as np
import pytest

from navsim_drivedpo.agent.pdm_closed_agent import PDMClosedAgent
from navsim_drivedpo.planning.emergency_brake import brake_trajectory, time_to_at_fault_collision
from navsim_drivedpo.planning.pdm_closed import (
    PDMClosedConfig,
    plan_pdm_closed,
    run_pdm_closed,
    to_ego_frame,
    with_pdm_closed_reference,
)
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring import ScoringContext, score_candidates

HERE = os.path.dirname(__file__)
FIX = os.path.join(HERE, "..", "fixtures")
sys.path.insert(0, os.path.join(HERE, "..", "scoring"))  # tests/scoring/rounding_edges.py
from rounding_edges import check_against_navsim  # noqa: E402

PDMC = sorted(glob.glob(os.path.join(FIX, "pdm_closed", "*.npz")))
DISCRETE = ("nc", "dac", "ddc", "ttc", "c")
MAX_POSITION_ERROR = 0.01  # m, over the 5 s plan (issue 4 acceptance); we actually reach ~1e-15


def _json_path(name):
    p = os.path.join(FIX, "scenes_json", name + ".json")
    return p if os.path.exists(p) else os.path.join(FIX, "pdm_closed", "scenes", name + ".json")


def _load(name):
    path = _json_path(name)
    with open(path) as fh:
        d = json.load(fh)
    scene = load_scene_json(path)
    current = {o["token"] for o in d["tracked_objects"]["frames"][0]}
    mask = np.array([t in current for t in scene.objects.tokens], bool)
    return path, scene, mask


@pytest.fixture(scope="module")
def runs():
    out = {}
    for f in PDMC:
        fx = np.load(f)
        name = str(fx["scene_name"])
        path, scene, mask = _load(name)
        out[name] = (fx, path, scene, run_pdm_closed(scene, current_mask=mask))
    return out


def test_fixtures_present():
    names = {os.path.basename(p)[:-4] for p in PDMC}
    assert len(names) >= 15 and {"straight_3lane_lead", "red_light_ahead", "overlap_at_t0"} <= names


@pytest.mark.parametrize("path", PDMC, ids=[os.path.basename(p)[:-4] for p in PDMC])
@pytest.mark.slow
def test_plan_matches_navsim(path, runs):
    name = os.path.basename(path)[:-4]
    fx, json_path, scene, res = runs[name]
    h = hashlib.sha256(open(json_path, "rb").read()).hexdigest()
    assert h == str(fx["scene_sha256"]), f"{name}: scene JSON changed since the fixture was made; regenerate it"
    assert res.best == int(fx["best"]), f"{name}: selected proposal {res.best}, NAVSIM {int(fx['best'])}"
    np.testing.assert_allclose(res.scores, fx["proposal_scores"], atol=1e-9, rtol=0, err_msg=f"{name}: proposal scores")
    np.testing.assert_allclose(
        res.proposals[:, :41], fx["proposal_se2"], atol=1e-6, rtol=0, err_msg=f"{name}: proposals"
    )
    assert res.trajectory.shape == (51, 8)
    err = np.hypot(*(res.trajectory[:, :2] - fx["trajectory"][:, :2]).T)
    assert err.max() <= MAX_POSITION_ERROR, f"{name}: max position error {err.max():.3g} m"
    dh = np.abs(np.angle(np.exp(1j * (res.trajectory[:, 2] - fx["trajectory"][:, 2]))))
    assert dh.max() <= 1e-6, f"{name}: heading error {dh.max()}"
    assert np.all(res.trajectory[:, 3:] == 0.0)  # NAVSIM caches poses only


@pytest.mark.parametrize("path", PDMC, ids=[os.path.basename(p)[:-4] for p in PDMC])
def test_scores_with_our_reference_match_navsim(path, runs):
    """Candidates scored against our PDM-Closed reference = NAVSIM pdm_score against NAVSIM's (real MetricCache)."""
    name = os.path.basename(path)[:-4]
    fx, _, scene, res = runs[name]
    cands = np.load(os.path.join(FIX, "navsim", "candidates_small.npy"))
    with_ours = dataclasses.replace(scene, reference=res.trajectory)
    tol = {**{k: 0.0 for k in DISCRETE}, "ep": 1e-6, "score": 1e-6}
    # equal to NAVSIM where its value does not hinge on the platform's rounding of nuPlan's "agent ahead" dot
    # product, equal to nuPlan's expression on the running machine where it does (tests/scoring/rounding_edges.py)
    scored = check_against_navsim(
        lambda: score_candidates(with_ours, cands, float(fx["pdms_interval"]), return_states=True),
        {k: fx["pdms_" + k] for k in tol},
        tol,
        lambda r: {k: getattr(r, k) for k in tol},
        name,
    ).result
    assert abs(scored.reference["progress_raw"] - float(fx["pdms_ref_progress_raw"])) <= 1e-6


def test_red_lights_are_obstacles(runs):
    ahead, partial, within = (runs[n][3] for n in ("red_light_ahead", "red_light_partial", "red_light_within"))
    base = runs["intersection_crossing_ttc"][3]
    # connector ahead: the plan stops short of it; partly on it: (almost) standing; within it: ignored
    assert np.hypot(*(ahead.trajectory[-1, :2] - ahead.trajectory[0, :2])) < 10.0
    assert np.hypot(*(partial.trajectory[-1, :2] - partial.trajectory[0, :2])) < 2.0
    np.testing.assert_array_equal(within.trajectory, base.trajectory)


def test_with_reference_and_agent():
    _, scene, _ = _load("straight_3lane_lead")
    new = with_pdm_closed_reference(scene)
    assert new.reference_origin == "pdm_closed" and new.reference.shape == (51, 8)
    assert scene.reference_origin != "pdm_closed"  # input untouched
    np.testing.assert_array_equal(new.reference, plan_pdm_closed(scene))
    agent = PDMClosedAgent()
    poses = agent.plan_poses(scene)
    assert poses.shape == (40, 3)
    np.testing.assert_array_equal(agent.compute_trajectory(None, scene).poses, poses)
    with pytest.raises(TypeError, match="MetricScene is required"):
        agent.compute_trajectory(scene)  # one type per call: a Trajectory of (agent_input, metric_scene)
    np.testing.assert_allclose(poses, to_ego_frame(new.reference, scene.ego.rear_axle), atol=0)
    assert 3.0 < poses[-1, 0] < 60.0 and abs(poses[-1, 1]) < 1.5
    res = score_candidates(new, poses[None], 0.1)
    assert res.score[0] > 0.9


def test_speed_limit_scales_targets():
    _, scene, _ = _load("straight_3lane_lead")
    assert np.allclose(run_pdm_closed(scene).target_velocities, [3, 6, 9, 12, 15])
    assert np.allclose(run_pdm_closed(scene, speed_limit_mps=10.0).target_velocities, [2, 4, 6, 8, 10])


def test_emergency_brake_opt_in():
    _, scene, _ = _load("reference_collides")  # the JSON reference runs into a stopped car
    ctx = ScoringContext.build(scene)
    tti = time_to_at_fault_collision(ctx, ctx.reference_poses)
    assert np.isfinite(tti) and 0.0 < tti <= 4.0
    assert time_to_at_fault_collision(ctx, ctx.reference_poses[:1].repeat(41, 0)) == float("inf")
    brake = brake_trajectory(scene)
    assert brake.shape == (51, 8) and np.allclose(brake[:, 2], scene.ego.rear_axle[2])
    # ego at 9 m/s > 5 m/s: the brake never applies; default config: no brake at all
    assert not run_pdm_closed(scene, PDMClosedConfig(emergency_brake=True)).braked
