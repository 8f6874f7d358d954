"""The v2 scorer's fast paths decide exactly as their reference forms: the compiled lane-keeping distance test
against shapely's ``distance``, the row-subsetting history comfort against all six checks on every row, the
v2.2 comfort filters against scipy's ``savgol_filter``."""

import os

import numpy as np
import pytest

from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2.comfort_v2 import history_comfort_checks, history_comfortable
from navsim_drivedpo.scoring.v2.epdms import LK_DEVIATION, V2Context, _lane_exceed, proposal_metrics_v2
from navsim_drivedpo.simulation.trajectory_interpolation import candidates_to_global_states

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures")
SCENES = os.path.join(FIX, "navsim_v2", "scenes")


def _states(name, n=256, seed=0):
    scene = load_scene_json(os.path.join(SCENES, name + ".json"))
    ctx = V2Context.build(scene)
    rng = np.random.default_rng(seed)
    t = np.arange(1, 9)[None, :] * 0.5
    v = rng.uniform(0, 15, (n, 1))
    yaw = rng.uniform(-0.3, 0.3, (n, 1))
    x = v * t * np.cos(yaw * t)
    y = v * t * np.sin(yaw * t) + rng.normal(0, 0.5, (n, 8))
    cands = np.stack([x, y, yaw * t], axis=-1)
    poses = candidates_to_global_states(cands, 0.5, scene.ego.rear_axle, int(scene.ego.time_us), "numpy")
    return ctx, proposal_metrics_v2(ctx, poses, "numpy")["states"]


@pytest.mark.parametrize("name", ["curved_narrow_road_dac", "v2_lk_outside", "intersection_crossing_ttc"])
def test_compiled_lane_test_equals_shapely(name):
    pytest.importorskip("numba")
    ctx, states = _states(name)
    from navsim_drivedpo.scoring.ego_geometry import ego_coords

    centers = ego_coords(states)[:, :, 4]
    rng = np.random.default_rng(1)
    pts = centers + rng.normal(0, 0.4, centers.shape)
    a = _lane_exceed(ctx.ctx, pts, "numba")
    b = _lane_exceed(ctx.ctx, pts, "numpy")
    assert 0 < b.sum() < b.size
    assert np.array_equal(a, b)
    # points exactly on the limit (distance 0.5 m from a straight piece) are decided like shapely too
    line = ctx.ctx.centerline_xy
    d = line[1] - line[0]
    n = np.array([-d[1], d[0]]) / np.hypot(*d)
    mid = (line[0] + line[1]) / 2.0
    edge = np.stack([mid + n * (LK_DEVIATION + e) for e in (-1e-12, 0.0, 1e-12, 1e-9, 2e-9)])[None]
    assert np.array_equal(_lane_exceed(ctx.ctx, edge, "numba"), _lane_exceed(ctx.ctx, edge, "numpy"))


def test_history_comfort_subsetting_equals_all_checks():
    ctx, states = _states("v2_hc_jerky_history", n=400)
    full = history_comfort_checks(ctx.history, states)
    fast = history_comfortable(ctx.history, states)
    assert 0 < fast.sum() < len(fast)
    assert np.array_equal(fast, full.all(axis=-1))


def test_v2_comfort_filters_equal_scipy():
    signal = pytest.importorskip("scipy.signal")
    from navsim_drivedpo.scoring.comfort import savgol

    rng = np.random.default_rng(3)
    for n in (36, 41, 50, 55):
        x = rng.normal(0, 2, (20, n))
        dx = float(np.diff(np.arange(n) * 0.1).mean())
        for w, p, d in ((8, 2, 0), (15, 2, 1), (5, 2, 1), (5, 3, 2), (5, 2, 2)):
            want = signal.savgol_filter(x, window_length=min(w, n), polyorder=p, deriv=d, delta=dx, axis=-1)
            got = savgol(x, w, p, d, dx if d else 1.0)
            assert np.abs(np.round(got, 8) - np.round(want, 8)).max() <= 1e-8
