"""Reactive (IDM traffic) EPDMS against the REAL NAVSIM v2.2 (dev/navsim_parity/v2_reactive).

Fixtures: tests/fixtures/navsim_v2_reactive/<scene>.npz, made by make_reactive_fixtures.py (one ``pdm_score``
call per candidate with ``NavsimIDMTrafficAgents`` as navsim_IDM_traffic_agents.yaml configures it,
human_penalty_filter True) on the scenes of tests/fixtures/navsim_v2_reactive/scenes/ (repo scenes plus a
``lane_graph`` block). Every discrete metric equal on every candidate, EP / EPDMS within 1e-9, the human's
own metrics equal, and the IDM vehicles of every candidate's world at the same poses. Where NAVSIM's own value
follows the platform's rounding (an object on the ego's axis: the "agent ahead" / "behind" dot product within
ulps of +-1), the expectation is nuPlan's expression on the running machine (tests/scoring/rounding_edges.py).
"""

import glob
import hashlib
import json
import os

import numpy as np
import pytest

import navsim_drivedpo.scoring.collisions as col
from navsim_drivedpo.scenes.lane_graph import lane_graph_from_json_dict
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2
from navsim_drivedpo.scoring.v2.reactive import ReactiveWorld, score_candidates_v2_reactive
from navsim_drivedpo.simulation.traffic_idm import simulate_idm

from rounding_edges import check_against_navsim, nuplan_angle  # tests/scoring/rounding_edges.py

HERE = os.path.dirname(__file__)
FIX = os.path.join(HERE, "..", "fixtures", "navsim_v2_reactive")
NPZ = [  # scene fixtures (two_stage.npz is tests/evaluation/test_two_stage.py's)
    p
    for p in sorted(glob.glob(os.path.join(FIX, "*.npz")))
    if os.path.exists(os.path.join(FIX, "scenes", os.path.basename(p)[:-4] + ".json"))
]
DISCRETE = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec")
TOL = 1e-9
TOLERANCES = {**{k: 0.0 for k in DISCRETE}, "ep": TOL, "score": TOL}
HUMAN = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc")
#: where NAVSIM's own TTC follows the platform's rounding (tests/scoring/rounding_edges.py): candidate 36 of
#: straight_3lane_lead and idm_stalled_parked, an IDM agent snapped on a baseline collinear with the ego's path, whose
#: "agent ahead" dot product lies within an ulp of 1 (the fixtures' machine: 1 - 1 ulp, ahead, TTC 0)
COLLINEAR = {("straight_3lane_lead", 36, "ttc"), ("idm_stalled_parked", 36, "ttc")}


def _load(npz):
    z = np.load(npz)
    name = str(z["scene_name"])
    path = os.path.join(FIX, "scenes", name + ".json")
    with open(path, "rb") as f:
        assert hashlib.sha256(f.read()).hexdigest() == str(z["scene_sha256"]), f"{name}: scene changed since fixture"
    with open(path) as f:
        graph = lane_graph_from_json_dict(json.load(f))
    return z, load_scene_json(path), graph


def _equal(got, want, label):
    same = (got == want) | (np.isnan(got) & np.isnan(want))
    bad = np.flatnonzero(~same)
    assert len(bad) == 0, (
        f"{label} differs on {len(bad)} candidates, e.g. #{bad[0]}: ours {got[bad[0]]} NAVSIM {want[bad[0]]}"
    )


def test_fixtures_present():
    assert len(NPZ) >= 8


@pytest.fixture(params=["numpy", "numba"])
def backend(request):
    if request.param == "numba":
        pytest.importorskip("numba")
    return request.param


def _values(z):
    def values(r):
        out = {k: getattr(r, k) for k in TOLERANCES}
        n = len(out["score"])
        out.update({"human_" + k: np.full(n, r.human[k]) for k in HUMAN if "human_" + k in z})
        return out

    return values


def _check(z, scene, graph, backend, world, rows=None, **kw):
    """The reactive scores of the fixture's candidates (``rows``: those only) against NAVSIM on the running machine."""
    cands = z["candidates"] if rows is None else z["candidates"][rows]
    score = lambda c: score_candidates_v2_reactive(
        scene, c, float(z["interval"]), graph, backend=backend, world=world, return_states=True
    )
    values = _values(z)
    tol = {**TOLERANCES, **{"human_" + k: 0.0 for k in HUMAN if "human_" + k in z}}
    sel = slice(None) if rows is None else rows
    stored = {k: (z[k][sel] if not k.startswith("human_") else np.full(len(cands), float(z[k]))) for k in tol}
    return check_against_navsim(
        lambda: score(cands), stored, tol, values, str(z["scene_name"]), run_rows=lambda r: score(cands[r]), **kw
    )


@pytest.mark.parametrize("npz", NPZ, ids=[os.path.basename(p)[:-4] for p in NPZ])
@pytest.mark.slow
def test_reactive_parity(npz, backend):
    z, scene, graph = _load(npz)
    assert z["valid"].all()
    world = ReactiveWorld(scene, graph)
    name = str(z["scene_name"])
    r = _check(z, scene, graph, backend, world).result  # every metric, EP, EPDMS and the human's own metrics
    assert np.max(np.abs(r.progress_raw - z["progress_raw"])) <= 1e-6
    if backend != "numpy":
        return
    # the IDM world each candidate was scored in
    tokens = [str(t) for t in z["veh_tokens"]]
    for i in range(len(z["candidates"])):
        roll = simulate_idm(*world.vehicles, r.states[i], world.ego_box, world.lane_map, world.cfg)
        assert roll.tokens == tokens
        np.testing.assert_array_equal(roll.present, z["veh_present"][i], err_msg=f"{name} #{i} presence")
        m = roll.present
        d = roll.poses[m] - z["veh_poses"][i][m]
        d[:, 2] = np.arctan2(np.sin(d[:, 2]), np.cos(d[:, 2]))
        assert np.abs(d).max(initial=0.0) <= 1e-9, f"{name} #{i}: IDM poses differ by {np.abs(d).max()}"


@pytest.mark.slow
def test_collinear_agent_is_ahead_as_in_nuplan():
    """The two candidates whose TTC hinges on the rounding of the "agent ahead" dot product: NAVSIM's stored TTC
    is one of the roundings, the scorer's is nuPlan's expression on the running machine."""
    for name in sorted({s for s, _, _ in COLLINEAR}):
        z, scene, graph = _load(os.path.join(FIX, name + ".npz"))
        rows = np.array(sorted({c for s, c, _ in COLLINEAR if s == name}))
        rep = _check(z, scene, graph, "numpy", ReactiveWorld(scene, graph), rows)
        assert rep.hinge == list(range(len(rows))), f"{name}: the candidates {rows.tolist()} hinge on rounding"
    # the edge itself: an object exactly on the ego's axis, where a plain a*b + c*d can round past 1
    h = np.arctan2(3.0, 4.0)
    rear = np.array([[300000.0, 4000000.0, h]])
    cen = rear[:, :2] + 7.0 * np.array([[np.cos(h), np.sin(h)]])
    want = nuplan_angle(rear[0, 0], rear[0, 1], h, cen[0, 0], cen[0, 1])
    got = col._relative_angle(rear, cen)[0]
    assert (np.isnan(got) and np.isnan(want)) or got == want


def test_reactive_differs_from_log_replay():
    """The fixtures exercise reaction: some candidate's metrics differ from the non-reactive scorer's."""
    changed = 0
    for npz in NPZ:
        z, scene, _ = _load(npz)
        lr = score_candidates_v2(scene, z["candidates"], float(z["interval"]), backend="numpy")
        for k in ("nc", "ttc", "score"):
            changed += int(np.sum(np.abs(getattr(lr, k) - z[k]) > 1e-12))
    assert changed > 0


@pytest.mark.slow
def test_shortcut_worlds_are_exact():
    """Candidates the shortcut scores in the ego-free world have exactly that world when simulated alone."""
    from navsim_drivedpo.simulation.pdm_simulator import simulate
    from navsim_drivedpo.simulation.trajectory_interpolation import candidates_to_global_states

    shared_total = 0
    for npz in NPZ:
        z, scene, graph = _load(npz)
        w = ReactiveWorld(scene, graph)
        poses = candidates_to_global_states(z["candidates"], 0.5, scene.ego.rear_axle, int(scene.ego.time_us), "numpy")
        states = simulate(poses, w.base.start_state, "numpy")
        mask = w.shared_mask(states)
        shared_total += int(mask.sum())
        rec: dict = {}
        free = simulate_idm(*w.vehicles, None, w.ego_box, w.lane_map, w.cfg, rec)
        for i in np.flatnonzero(mask):
            roll = simulate_idm(*w.vehicles, states[i], w.ego_box, w.lane_map, w.cfg)
            np.testing.assert_array_equal(roll.present, free.present)
            np.testing.assert_array_equal(roll.poses, free.poses)
    assert shared_total >= 100


@pytest.mark.slow
def test_shortcut_off_gives_the_same_scores():
    z, scene, graph = _load(os.path.join(FIX, "straight_3lane_lead.npz"))
    a = score_candidates_v2_reactive(scene, z["candidates"], 0.5, graph, backend="numpy", human_filter=False)
    b = score_candidates_v2_reactive(
        scene, z["candidates"], 0.5, graph, backend="numpy", human_filter=False, shortcut=False
    )
    for k in DISCRETE + ("ep", "score", "progress_raw"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


SAMPLE = sorted(glob.glob(os.path.join(FIX, "vocab_sample", "*.npz")))


@pytest.mark.parametrize("npz", SAMPLE, ids=[os.path.basename(p)[:-4] for p in SAMPLE])
@pytest.mark.slow
def test_vocabulary_sample_reactive_parity(npz, vocab_8192_path):
    """96 public-vocabulary anchors at 0.1 s per scene (``anchor_rows``), real NAVSIM v2.2 reactive scores."""
    z = np.load(npz)
    name = str(z["scene_name"])
    with open(vocab_8192_path, "rb") as f:
        assert hashlib.sha256(f.read()).hexdigest() == str(z["vocab_sha256"])
    _, scene, graph = _load(os.path.join(FIX, name + ".npz"))
    cands = np.load(vocab_8192_path).astype(np.float64)[z["anchor_rows"]]
    assert z["valid"].all()
    score = lambda c: score_candidates_v2_reactive(scene, c, 0.1, graph, backend="numpy", return_states=True)
    stored = {k: z[k] for k in TOLERANCES}
    values = lambda r: {k: getattr(r, k) for k in TOLERANCES}
    check_against_navsim(lambda: score(cands), stored, TOLERANCES, values, name, run_rows=lambda r: score(cands[r]))
