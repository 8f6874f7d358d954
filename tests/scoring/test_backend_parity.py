"""The compiled backend (numba kernels) against the numpy reference path, on every JSON fixture scene, on
synthetic scenes and on random anchor sets: simulated states within 1e-9, every discrete metric equal, EP,
PDMS and raw progress within 1e-9 (1e-3 for anchors that turn in place, see TURNING_IN_PLACE_TOL); and the
kernels one by one on adversarial inputs (points on polygon boundaries and polyline vertices, touching
boxes)."""

import glob
import os

import numpy as np
import pytest
import shapely

pytest.importorskip("numba")

from navsim_drivedpo.scenes.scene_json import load_scene_json  # noqa: E402
from navsim_drivedpo.scoring import score_candidates  # noqa: E402
from navsim_drivedpo.scoring.scene_context import ScoringContext  # noqa: E402
from navsim_drivedpo.simulation.pdm_simulator import simulate  # noqa: E402
from navsim_drivedpo.simulation.trajectory_interpolation import candidates_to_global_states  # noqa: E402

HERE = os.path.dirname(__file__)
SCENES = sorted(glob.glob(os.path.join(HERE, "..", "fixtures", "scenes_json", "*.json")))
DISCRETE = ("nc", "dac", "ddc", "ttc", "c")
TOL = 1e-9
# Anchors that turn in place (no displacement, the heading changes) are ill-conditioned in NAVSIM's tracker itself:
# their reference poses all sit on the start pose up to the rounding of the footprint round trip, so the fitted
# velocity profile is that rounding noise (|v| ~ 1e-15 m/s near the map origin) and the curvature profile fitted
# through it (heading change / (v dt), regularised) depends on the last bits of every pose's cos / sin. The numpy
# path takes numpy's vectorized sin / cos, the kernels the C library's; where the two differ by an ulp (numpy
# 1.23.4's AVX-512 build: on about half of all arguments; numpy 2.x: nowhere measured), such an anchor's curvature
# differs by up to ~1e-6 1/m and its simulated states drift apart by up to 4.2e-5 (raw progress 8.0e-6 m, EP
# 1.1e-7, PDMS 4.4e-8, measured on the fixture scenes). Their continuous values (states, raw progress, EP, PDMS)
# are compared within this tolerance, their discrete metrics exactly; every other candidate within TOL. The
# kernels themselves are held to TOL on such anchors where both backends get the same reference poses
# (test_simulation_kernel_agrees_with_stopping_and_saturated_steering). docs/pdms.md §14.
TURNING_IN_PLACE_TOL = 1e-3


def turning_in_place(cands: np.ndarray) -> np.ndarray:
    """(N,) mask of the (N, T, 3) ego-frame anchors with no displacement at all and a changing heading."""
    return np.all(cands[..., :2] == 0.0, axis=(1, 2)) & (np.ptp(cands[..., 2], axis=1) > 0.0)


def random_anchors(n: int, seed: int) -> np.ndarray:
    """(n, 40, 3) ego-frame trajectories at 0.1 s: random speed, acceleration and yaw-rate profiles, some
    reversing, some standing still, some with sharp turns (steering saturates)."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, 41) * 0.1
    v0 = rng.uniform(-3.0, 22.0, (n, 1))
    acc = rng.normal(0.0, 2.5, (n, 1)) + rng.normal(0.0, 1.0, (n, 40)).cumsum(axis=1) * 0.05
    v = v0 + acc * t
    v[: n // 10] = 0.0  # standing
    yaw_rate = rng.normal(0.0, 0.3, (n, 1)) * rng.choice([0.0, 1.0, 4.0], (n, 1)) + rng.normal(0.0, 0.05, (n, 40))
    h = np.cumsum(yaw_rate * 0.1, axis=1)
    x = np.cumsum(v * np.cos(h) * 0.1, axis=1)
    y = np.cumsum(v * np.sin(h) * 0.1, axis=1)
    return np.stack([x, y, h], axis=-1)


def _compare(a, b, label, loose=None):
    """Discrete metrics equal on every candidate; continuous values within TOL, within TURNING_IN_PLACE_TOL on
    the candidates of the (N,) mask ``loose``."""
    for k in DISCRETE:
        bad = np.flatnonzero(getattr(a, k) != getattr(b, k))
        assert len(bad) == 0, f"{label}: {k} differs on {len(bad)} candidates, e.g. #{bad[0]}"
    tol = np.where(np.zeros(len(a.score), bool) if loose is None else loose, TURNING_IN_PLACE_TOL, TOL)
    for k in ("ep", "score", "progress_raw"):
        excess = np.abs(getattr(a, k) - getattr(b, k)) - tol
        i = int(excess.argmax())
        assert excess[i] <= 0.0, f"{label}: |d{k}| {excess[i] + tol[i]} at #{i} (tolerance {tol[i]})"
    for k in ("nc", "dac", "progress_raw", "ttc", "c", "ddc"):
        assert abs(a.reference[k] - b.reference[k]) <= TOL, f"{label}: reference {k}"
    if a.states is not None:
        excess = np.abs(a.states - b.states).reshape(len(tol), -1).max(axis=1) - tol
        i = int(excess.argmax())
        assert excess[i] <= 0.0, f"{label}: states differ by {excess[i] + tol[i]} at #{i} (tolerance {tol[i]})"


def _both(scene, cands, interval, label):
    a = score_candidates(scene, cands, interval, return_states=True, backend="numpy")
    b = score_candidates(scene, cands, interval, return_states=True, backend="numba")
    _compare(a, b, label, turning_in_place(cands))
    return a


@pytest.mark.parametrize("path", SCENES, ids=[os.path.basename(p)[:-5] for p in SCENES])
@pytest.mark.slow
def test_random_anchor_sets_agree(path):
    scene = load_scene_json(path)
    seed = sum(map(ord, os.path.basename(path)))
    anchors = random_anchors(1500, seed)
    assert turning_in_place(anchors).sum() == 150  # the standing tenth only: the rest is held to TOL
    a = _both(scene, anchors, 0.1, os.path.basename(path))
    # the anchors exercise the metrics both ways on most scenes (not a tautology of all-ones results)
    assert len(np.unique(a.score)) > 2


def test_scene_with_few_candidates_and_coarse_interval_agree():
    scene = load_scene_json(SCENES[0])
    cands = random_anchors(40, 5)[:, 4::5]  # (40, 8, 3) at 0.5 s: the direct (raster-free) membership path
    _both(scene, cands, 0.5, "0.5 s")


@pytest.mark.slow
def test_full_vocabulary_agrees(vocab_8192_path):
    vocab = np.load(vocab_8192_path).astype(np.float64)
    for path in SCENES[::4]:
        _both(load_scene_json(path), vocab, 0.1, os.path.basename(path))


@pytest.mark.parametrize("family", ["lead_braking", "intersection", "multilane_lane_change"])
@pytest.mark.slow
def test_synthetic_scenes_agree(family):
    from navsim_drivedpo.synthetic.generator import generate_scene

    scene = generate_scene(family, 7, 2).metric
    _both(scene, random_anchors(1200, 11), 0.1, family)


def test_simulation_kernel_agrees_with_stopping_and_saturated_steering():
    scene = load_scene_json(SCENES[0])
    ctx = ScoringContext.build(scene)
    cands = random_anchors(600, 2)
    cands[100:150, :, 2] += np.linspace(0, 3.0, 40)  # heading runs away: large lateral errors, steering clipped
    poses = candidates_to_global_states(cands, 0.1, scene.ego.rear_axle, int(scene.ego.time_us))
    for start_v in (0.0, 0.1, 12.0):
        start = ctx.start_state.copy()
        start[3] = start_v
        a = simulate(poses, start, "numpy")
        b = simulate(poses, start, "numba")
        assert np.abs(a - b).max() <= 1e-9
        if start_v > 1.0:
            assert np.abs(a[100:150, :, 7]).max() == pytest.approx(np.pi / 3)  # the steering clip is exercised


@pytest.mark.parametrize("interval,stride", [(0.1, 1), (0.5, 5)])
def test_global_states_kernels_agree(interval, stride):
    """Stage A (ego frame -> 41 global states): the compiled kernels against the numpy path on every scene."""
    for path in SCENES:
        scene = load_scene_json(path)
        cands = random_anchors(800, 4)[:, stride - 1 :: stride]
        args = (cands, interval, scene.ego.rear_axle, int(scene.ego.time_us))
        a = candidates_to_global_states(*args)
        b = candidates_to_global_states(*args, backend="numba")
        assert a.shape == b.shape == (800, 41, 3)
        assert np.abs(a - b).max() <= 1e-9, os.path.basename(path)


def test_oncoming_window_sums_are_numpys_bit_for_bit():
    """DDC thresholds compare window sums with 2 m and 6 m: the kernel's sums must be numpy's exactly."""
    from navsim_drivedpo.scoring.kernels import oncoming_progress_max

    rng = np.random.default_rng(8)
    P, T = 5000, 41
    coords = np.zeros((P, T, 5, 2))
    coords[:, :, 4] = np.cumsum(rng.normal(0, 1, (P, T, 2)) * rng.uniform(0, 3, (P, 1, 1)), axis=1)
    oncoming = rng.uniform(size=(P, T)) < rng.uniform(0, 1, (P, 1))
    oncoming[:100] = False
    prog = np.zeros((P, T))
    prog[:, 1:] = np.linalg.norm(coords[:, 1:, 4] - coords[:, :-1, 4], axis=-1)
    prog[~oncoming] = 0.0
    want = np.stack([prog[:, max(0, t - 10) : t + 1].sum(axis=-1) for t in range(T)], axis=-1).max(axis=-1)
    np.testing.assert_array_equal(oncoming_progress_max(coords, oncoming, 10), want)


def test_locate_points_is_shapely_line_locate_point():
    from navsim_drivedpo.scoring.kernels import locate_points

    rng = np.random.default_rng(0)
    line = np.cumsum(rng.normal(0.0, 3.0, (60, 2)), axis=0)
    line[10] = line[9]  # a zero-length segment
    line[30:33] = line[30] + np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 0.0]])  # a back-and-forth spike
    pts = np.concatenate(
        [
            rng.uniform(line.min(0) - 5, line.max(0) + 5, (3000, 2)),
            line,  # vertices
            (line[1:] + line[:-1]) / 2.0,  # segment midpoints
            line[:-1] + rng.uniform(0, 1, (59, 1)) * (line[1:] - line[:-1]),  # points on segments
        ]
    )
    want = shapely.line_locate_point(shapely.LineString(line), shapely.points(pts))
    got = locate_points(line, pts[:, 0].copy(), pts[:, 1].copy())
    np.testing.assert_array_equal(got, want)


def test_raster_membership_on_boundaries_agrees():
    scene = load_scene_json(SCENES[0])
    ctx = ScoringContext.build(scene)
    raster = ctx.map_raster()
    rng = np.random.default_rng(1)
    rings = [np.asarray(e, dtype=np.float64) for e in scene.map.exteriors]
    on_edges = np.concatenate([r[:-1] + rng.uniform(0, 1, (len(r) - 1, 1)) * (r[1:] - r[:-1]) for r in rings])
    vertices = np.concatenate(rings)
    cx, cy = ctx.ego_center
    far = rng.uniform(-150, 150, (500, 2)) + [cx, cy]  # some outside the raster region (direct tests)
    near = rng.uniform(-60, 60, (20000, 2)) + [cx, cy]
    pts = np.concatenate([on_edges, vertices, far, near])
    a = raster.membership(pts[:, 0], pts[:, 1], backend="numpy")
    b = raster.membership(pts[:, 0], pts[:, 1], backend="numba")
    np.testing.assert_array_equal(a, b)
    assert a.any()


def test_touching_boxes_go_to_geos_in_both_backends():
    """An object box placed exactly flush with the ego box at t = 0 (margin 0): both backends decide the pair
    with GEOS (touching counts) and agree."""
    from navsim_drivedpo.scoring import collisions
    from navsim_drivedpo.scoring.ego_geometry import ego_coords

    scene = load_scene_json(os.path.join(HERE, "..", "fixtures", "scenes_json", "overlap_at_t0.json"))
    ctx = ScoringContext.build(scene)
    cands = random_anchors(200, 9)
    poses = candidates_to_global_states(cands, 0.1, scene.ego.rear_axle, int(scene.ego.time_us))
    states = simulate(poses, ctx.start_state, "numpy")
    coords = ego_coords(states)
    cos, sin = np.cos(states[..., 2]), np.sin(states[..., 2])
    a = collisions.box_contacts(ctx, coords[:, :, :4], coords[:, :, 4], cos, sin, 0, first_only=True)
    b = collisions.compiled_contacts(ctx, states, coords, cos, sin)[:3]
    order = lambda r: np.lexsort((r[1], r[2], r[0]))  # the backends list the contacts in different orders
    a = [x[order(a)] for x in a]
    b = [x[order(b)] for x in b]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert len(a[0]) > 0
