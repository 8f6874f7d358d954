"""The compiled kernels that replace a library call of the numpy path return that call's answers: GEOS's
prepared point-in-polygon (shapely.contains_xy) on points on edges, on vertices and 1e-12 m off them; the map
raster built with it; comfort with numpy's own filter products; the fused simulation + boxes within ulps of
ego_geometry.ego_coords; the allocator setting."""

import glob
import os
import subprocess
import sys

import numpy as np
import pytest
import shapely

pytest.importorskip("numba")

from navsim_drivedpo.scenes.scene_json import load_scene_json  # noqa: E402
from navsim_drivedpo.scoring.comfort import comfort, comfort_compiled  # noqa: E402
from navsim_drivedpo.scoring.ego_areas import ego_areas  # noqa: E402
from navsim_drivedpo.scoring.ego_geometry import ego_coords  # noqa: E402
from navsim_drivedpo.scoring.kernels import contains_points  # noqa: E402
from navsim_drivedpo.scoring.polygon_raster import MapRaster, polygon_segment_bands  # noqa: E402
from navsim_drivedpo.scoring.scene_context import RASTER_HALF_SIZE, ScoringContext  # noqa: E402
from navsim_drivedpo.simulation.pdm_simulator import simulate, simulate_with_boxes  # noqa: E402
from navsim_drivedpo.simulation.trajectory_interpolation import candidates_to_global_states  # noqa: E402

HERE = os.path.dirname(__file__)
SCENES = sorted(glob.glob(os.path.join(HERE, "..", "fixtures", "scenes_json", "*.json")))


def _adversarial_points(poly, rng, n_box=2000):
    ring = shapely.get_coordinates(poly)
    a, b = ring[:-1], ring[1:]
    u = rng.uniform(0, 1, (len(a), 8, 1))
    on = (a[:, None] + u * (b - a)[:, None]).reshape(-1, 2)  # on the edges (up to rounding)
    off = on + rng.normal(0, 1e-12, on.shape)
    near = on + rng.normal(0, 1e-6, on.shape)
    lo, hi = np.array(shapely.bounds(poly)).reshape(2, 2)
    box = rng.uniform(lo - 1.0, hi + 1.0, (n_box, 2))
    k = rng.integers(0, len(ring), 500)
    aligned = np.stack([ring[k, 0] + rng.choice([0.0, 1e-9, -1e-9, 0.5], 500), ring[k, 1]], axis=-1)
    return np.concatenate([on, off, near, ring, (a + b) / 2, box, aligned])


def _check_polygons(polys, rng):
    polys = np.asarray(polys, dtype=object)
    shapely.prepare(polys)
    geom = polygon_segment_bands(polys)
    n = 0
    for q, poly in enumerate(polys):
        pts = _adversarial_points(poly, rng)
        want = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
        got = contains_points(q, np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), geom)
        np.testing.assert_array_equal(got, want, err_msg=f"polygon {q}")
        n += len(pts)
    return n


@pytest.mark.slow
def test_point_in_polygon_is_geos_on_scene_polygons():
    rng = np.random.default_rng(3)
    n = sum(_check_polygons(ScoringContext.build(load_scene_json(p)).polygons, rng) for p in SCENES)
    assert n > 50000


def test_point_in_polygon_is_geos_on_rectangles_holes_and_long_rings():
    rng = np.random.default_rng(4)
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    polys = [
        shapely.box(1.0, 2.0, 5.5, 7.25),  # GEOS's rectangle shortcut
        shapely.Polygon([(0, 0), (4, 0), (4, 3), (2, 3), (2, 1), (0, 1)]),  # concave, horizontal edges
        shapely.Polygon([(0.1, 0.1), (3.3, 0.7), (1.7, 2.9)]),
        shapely.box(-3, -3, 3, 3).difference(shapely.box(-1, -1, 1, 1)),  # a hole
        shapely.Polygon(np.stack([664000.0 + 30 * np.cos(t), 3997000.0 + 12 * np.sin(t)], -1)),  # UTM-sized, banded
    ]
    _check_polygons(polys, rng)


def test_raster_built_with_the_compiled_point_in_polygon_is_the_same():
    for path in SCENES[::3]:
        ctx = ScoringContext.build(load_scene_json(path))
        cx, cy = ctx.ego_center
        h = RASTER_HALF_SIZE
        region = (cx - h, cy - h, cx + h, cy + h)
        a = MapRaster(ctx.polygons, region, backend="numpy")
        b = MapRaster(ctx.polygons, region, backend="numba")
        for k in ("inside", "ex_ptr", "ex_poly"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=f"{os.path.basename(path)} {k}")


def test_ego_areas_compiled_match_with_points_outside_the_raster():
    rng = np.random.default_rng(5)
    ctx = ScoringContext.build(load_scene_json(SCENES[0]))
    cx, cy = ctx.ego_center
    coords = np.empty((300, 41, 5, 2))
    coords[..., 0] = cx + rng.uniform(-120, 120, (300, 1, 1)) + rng.normal(0, 1.5, (300, 41, 5))
    coords[..., 1] = cy + rng.uniform(-120, 120, (300, 1, 1)) + rng.normal(0, 1.5, (300, 41, 5))
    ctx.map_raster()
    for x, y in zip(ego_areas(ctx, coords, "numpy"), ego_areas(ctx, coords, "numba")):
        np.testing.assert_array_equal(x, y)


def random_anchors(n: int, seed: int) -> np.ndarray:
    """(n, 40, 3) ego-frame trajectories at 0.1 s (as test_backend_parity's): random speeds, accelerations and
    yaw rates, some reversing, some standing."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, 41) * 0.1
    acc = rng.normal(0.0, 2.5, (n, 1)) + rng.normal(0.0, 1.0, (n, 40)).cumsum(axis=1) * 0.05
    v = rng.uniform(-3.0, 22.0, (n, 1)) + acc * t
    v[: n // 10] = 0.0
    yaw_rate = rng.normal(0.0, 0.3, (n, 1)) * rng.choice([0.0, 1.0, 4.0], (n, 1)) + rng.normal(0.0, 0.05, (n, 40))
    h = np.cumsum(yaw_rate * 0.1, axis=1)
    return np.stack([np.cumsum(v * np.cos(h) * 0.1, 1), np.cumsum(v * np.sin(h) * 0.1, 1), h], axis=-1)


def _states(n, seed):
    scene = load_scene_json(SCENES[seed % len(SCENES)])
    ctx = ScoringContext.build(scene)
    poses = candidates_to_global_states(random_anchors(n, seed), 0.1, scene.ego.rear_axle, int(scene.ego.time_us))
    return simulate(poses, ctx.start_state, "numpy"), poses, ctx


def test_comfort_compiled_is_numpys():
    states, _, _ = _states(3000, 1)
    rng = np.random.default_rng(2)
    lateral = states.copy()
    lateral[::4, :, 6] = rng.normal(0.0, 2.0, (len(lateral[::4]), 41))  # nonzero ay: the lateral check runs
    turning = states.copy()
    turning[:, :, 2] = (turning[:, :, 2] + np.linspace(0, 9.0, 41) + np.pi) % (2 * np.pi) - np.pi  # unwrap
    for x in (states, lateral, turning, states[:700]):
        a, b = comfort(x), comfort_compiled(x)
        np.testing.assert_array_equal(a, b)
    assert 0.0 < comfort(states).mean() < 1.0


def test_fused_simulation_boxes_within_ulps_of_ego_coords():
    _, poses, ctx = _states(800, 2)
    states, coords, cos, sin = simulate_with_boxes(poses, ctx.start_state)
    assert np.abs(cos - np.cos(states[..., 2])).max() <= 1e-15  # libm's cos / sin (numpy's may differ by an ulp)
    assert np.abs(sin - np.sin(states[..., 2])).max() <= 1e-15
    assert np.abs(coords - ego_coords(states)).max() <= 1e-9


def test_allocator_setting_once_and_opt_out():
    code = "from navsim_drivedpo.scoring.allocator import keep_freed_memory as k; a = k(); b = k(); print(a, b, a == b)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[2] == "True" and out[0] in ("True", "False")
    env = dict(os.environ, DRIVEDPO_MALLOC_TUNE="0")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.split()[0] == "False"
