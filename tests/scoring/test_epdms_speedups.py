"""The v2 scorer's compiled fast paths decide exactly as the numpy forms: the TLC separating-axis prefilter
(on / off, both backends), the compiled history comfort (band sums with a rigorous error bound, uncertain rows
through the numpy form) and the compiled EC features, on the fixture scenes with the 8192-anchor vocabulary
(when ../shared/data has it) or random candidates, plus candidates pushed onto the comfort bounds."""

import os

import numpy as np
import pytest

from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.comfort import filter_matrix
from navsim_drivedpo.scoring.v2 import epdms as E
from navsim_drivedpo.scoring.v2.comfort_v2 import (
    SG_TOL,
    _band_filter,
    history_comfort_checks,
    history_comfortable,
    two_frame_extended_comfort,
)
from navsim_drivedpo.simulation.pdm_simulator import simulate
from navsim_drivedpo.simulation.trajectory_interpolation import candidates_to_global_states

pytest.importorskip("numba")

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures")
SCENES = os.path.join(FIX, "navsim_v2", "scenes")
VOCAB = os.path.join(os.path.dirname(__file__), "..", "..", "..", "shared", "data", "navtrain_vocab_8192.npy")


def _candidates(n, seed):
    """(n, T, 3) ego-frame candidates and their interval: vocabulary anchors, scaled at random, or random arcs."""
    rng = np.random.default_rng(seed)
    if os.path.exists(VOCAB):
        vocab = np.asarray(np.load(VOCAB), np.float64)
        pick = vocab[rng.choice(len(vocab), n, replace=n > len(vocab))]
        return pick * (1 + 0.05 * rng.standard_normal(pick.shape)), 0.1
    t = np.arange(1, 9)[None, :] * 0.5
    v = rng.uniform(0, 15, (n, 1))
    yaw = rng.uniform(-0.3, 0.3, (n, 1))
    x = v * t * np.cos(yaw * t)
    y = v * t * np.sin(yaw * t) + rng.normal(0, 0.5, (n, 8))
    return np.stack([x, y, yaw * t], axis=-1), 0.5


def _simulated(name, n=4096, seed=0):
    scene = load_scene_json(os.path.join(SCENES, name + ".json"))
    ctx = E.V2Context.build(scene)
    cands, dt = _candidates(n, seed)
    poses = candidates_to_global_states(cands, dt, scene.ego.rear_axle, int(scene.ego.time_us), "numpy")
    return scene, ctx, simulate(poses, ctx.ctx.start_state, "numpy")


@pytest.mark.parametrize("name", ["v2_irregular_times_offroute_red", "v2_red_light_stopline", "v2_red_light_inside_t0"])
@pytest.mark.slow
def test_tlc_prefilter_changes_no_decision(name, monkeypatch):
    from navsim_drivedpo.scoring.ego_geometry import ego_coords

    _, ctx, states = _simulated(name)
    coords = ego_coords(states)
    monkeypatch.setattr(E, "TLC_SEPARATION", 0.0)  # no separating-axis prefilter: bounds, corners, shapely
    want = E._tlc(ctx, coords, "numpy")
    assert 0 < (want == 0).sum() < len(want) or name == "v2_red_light_inside_t0"
    assert np.array_equal(E._tlc(ctx, coords, "numba"), want)
    monkeypatch.setattr(E, "TLC_SEPARATION", 1e-6)
    for backend in ("numpy", "numba"):
        assert np.array_equal(E._tlc(ctx, coords, backend), want), backend


def test_tlc_separated_boxes_touching_polygon():
    """Boxes touching a red polygon edge or corner (distance 0) and 1e-9 m away are never called separated."""
    import shapely

    poly = shapely.Polygon([(0, 0), (10, 2), (9, 6), (-1, 4)])
    axes = E._hull_axes(poly)
    quads, touch = [], []
    for gap in (0.0, 1e-9, 1e-7, 1e-3, 0.5):
        for (ax_, ay_), (bx, by) in (((0, 0), (10, 2)), ((10, 2), (9, 6))):
            d = np.array([bx - ax_, by - ay_], float)
            nrm = np.array([d[1], -d[0]]) / np.hypot(*d)  # outward for this ring
            base = np.array([ax_, ay_]) + 0.5 * d + nrm * gap
            u = d / np.hypot(*d)
            q = np.stack([base - u, base + u, base + u + 2 * nrm, base - u + 2 * nrm])
            quads.append(q)
            touch.append(shapely.intersects(poly, shapely.Polygon(q)))
    quads = np.array(quads)
    for backend in ("numpy", "numba"):
        sep = E._boxes_separated(quads, axes, backend)
        assert not (sep & np.array(touch)).any()
        assert sep[-2:].all()  # 0.5 m away: separated


@pytest.mark.parametrize(
    "name", ["straight_3lane_lead", "v2_hc_jerky_history", "stopped_ego", "curved_narrow_road_dac"]
)
def test_compiled_history_comfort_equals_numpy(name):
    _, ctx, states = _simulated(name, seed=1)
    want = history_comfortable(ctx.history, states)
    assert 0 < want.sum() < len(want)
    assert np.array_equal(history_comfortable(ctx.history, states, "numba"), want)
    assert np.array_equal(want, history_comfort_checks(ctx.history, states).all(axis=-1))


def test_compiled_history_comfort_on_the_bounds():
    """Candidates scaled so that their filtered series straddle the comfort bounds (the rows the compiled path
    must hand to the numpy form), a lateral acceleration channel and non-finite values."""
    _, ctx, states = _simulated("v2_hc_jerky_history", n=1024, seed=2)
    rng = np.random.default_rng(3)
    rows = []
    for scale in np.linspace(0.5, 3.0, 64):
        s = states[rng.integers(len(states), size=16)].copy()
        s[..., 5] *= scale
        s[..., 9] *= scale
        rows.append(s)
    s = np.concatenate(rows)
    s[::7, :, 6] = rng.normal(0, 2.0, s[::7, :, 6].shape)  # lateral acceleration present
    s[5, 3, 5] = np.nan
    s[11, 20, 2] = np.inf
    want = history_comfortable(ctx.history, s)
    assert 0 < want.sum() < len(want)
    assert np.array_equal(history_comfortable(ctx.history, s, "numba"), want)
    hist = ctx.history.copy()
    hist[:, 6] = 0.3  # a history with lateral acceleration
    assert np.array_equal(history_comfortable(hist, s, "numba"), history_comfortable(hist, s))
    assert np.array_equal(history_comfortable(hist[:0], s, "numba"), history_comfortable(hist[:0], s))


@pytest.mark.parametrize("gap", [5, 4])
def test_compiled_extended_comfort_equals_numpy(gap):
    scene, _, states = _simulated("straight_3lane_lead", seed=4)
    prev = scene.v2.previous_states if scene.v2.has_previous else states[0]
    mixed = 0
    own = [np.concatenate([states[i, :gap], states[i, :-gap]]) for i in (17, 1234)]  # prev[k:] = states[i, :-k]
    for p in [prev] + own:
        want = two_frame_extended_comfort(states, p, gap)
        assert np.array_equal(two_frame_extended_comfort(states, p, gap, "numba"), want)
        mixed += bool(0 < want.sum() < len(want))
    assert mixed


def test_band_sums_certain_values_equal_every_matmul_shape():
    """Where the compiled rounding counts as certain, it equals np.round(x @ F, 8) for the full matrix product
    and for row subsets (whose BLAS sums differ in the last bits)."""
    from navsim_drivedpo.scoring.v2.kernels_v2 import sg_round8

    rng = np.random.default_rng(5)
    for n in (36, 55):
        dx = float(np.diff(np.arange(n) * 0.1).mean())
        for w, p, d, delta in ((8, 2, 0, 1.0), (15, 2, 1, dx), (5, 3, 2, dx), (5, 2, 1, dx), (5, 2, 2, dx)):
            F = filter_matrix(n, w, p, d, delta)
            x = rng.normal(0, 3, (4096, n)) + rng.uniform(-3, 3, (4096, 1))
            got, amb = sg_round8(x, *_band_filter(n, w, p, d, delta), SG_TOL)
            full = np.round(x @ F, 8)
            sure = ~amb
            assert sure.mean() > 0.5
            assert np.array_equal(got[sure], full[sure])
            for size in (1, 3, 17, 100):
                r = np.flatnonzero(sure)[:size]
                assert np.array_equal(got[r], np.round(x[r] @ F, 8))


def test_scores_equal_across_backends_on_red_light_scene():
    scene = load_scene_json(os.path.join(SCENES, "v2_irregular_times_offroute_red.json"))
    cands, dt = _candidates(2048, 6)
    a = E.score_candidates_v2(scene, cands, dt, backend="numpy")
    b = E.score_candidates_v2(scene, cands, dt, backend="numba")
    for k in ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec"):
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    assert (a.tlc == 0).any() and (a.hc == 0).any()


@pytest.mark.parametrize("name", ["intersection_crossing_ttc", "v2_red_light_stopline"])
def test_intersection_test_by_raster_equals_shapely(name):
    from navsim_drivedpo.scoring.ego_areas import ego_areas
    from navsim_drivedpo.scoring.ego_geometry import ego_coords

    _, ctx, states = _simulated(name, seed=7)
    coords = ego_coords(states)
    ego_areas(ctx.ctx, coords, "numba")  # builds the scene's raster, as the scorer does first
    assert ctx.ctx.raster is not None
    rng = np.random.default_rng(8)
    pts = coords[:, :, 4] + rng.normal(0, 1.0, coords[:, :, 4].shape)
    want = E._in_intersection(ctx.ctx, pts, "numpy")
    assert 0 < want.sum() < want.size
    assert np.array_equal(E._in_intersection(ctx.ctx, pts, "numba"), want)


@pytest.mark.parametrize(
    "name", ["v2_lk_inside", "v2_lk_outside", "intersection_crossing_ttc", "curved_narrow_road_dac"]
)
@pytest.mark.slow
def test_compiled_lane_keeping_equals_numpy(name):
    from navsim_drivedpo.scoring.ego_geometry import ego_coords

    _, ctx, states = _simulated(name, seed=9)
    centers = ego_coords(states)[:, :, 4]
    rng = np.random.default_rng(10)
    for noise in (0.0, 0.3, 0.6):
        pts = centers + rng.normal(0, noise, centers.shape) if noise else centers
        inter = E._in_intersection(ctx.ctx, pts)
        want = E._lane_keeping(ctx.ctx, pts, inter, "numpy")
        assert np.array_equal(E._lane_keeping(ctx.ctx, pts, inter, "numba"), want), noise
    # points exactly at the limit from the centreline, for 25 steps: the rows go through shapely
    line = ctx.ctx.centerline_xy
    d = line[1] - line[0]
    nrm = np.array([-d[1], d[0]]) / np.hypot(*d)
    mid = (line[0] + line[1]) / 2.0
    edge = np.stack([np.tile(mid + nrm * (E.LK_DEVIATION + e), (25, 1)) for e in (-1e-12, 0.0, 1e-12, 1e-9, 1e-3)])
    none = np.zeros(edge.shape[:2], bool)
    assert np.array_equal(E._lane_keeping(ctx.ctx, edge, none, "numba"), E._lane_keeping(ctx.ctx, edge, none, "numpy"))
