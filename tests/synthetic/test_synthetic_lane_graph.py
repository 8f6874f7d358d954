"""Every synthetic scene has a lane graph from its road model, and reactive IDM traffic drives on it."""

import numpy as np
import pytest
import shapely

from navsim_drivedpo.scenes.io import list_scene_files, load_scene
from navsim_drivedpo.scoring.v2.reactive import ReactiveWorld, score_candidates_v2_reactive
from navsim_drivedpo.simulation.traffic_idm import simulate_idm
from navsim_drivedpo.synthetic.families import FAMILIES
from navsim_drivedpo.synthetic.generator import generate_scene, generate_suite
from navsim_drivedpo.synthetic.world import DEFAULT_SPEED_LIMIT_MPS


@pytest.mark.parametrize("family", list(FAMILIES))
def test_every_lane_has_a_baseline_inside_its_polygon(family):
    rec = generate_scene(family, 0, 0)
    g = rec.lane_graph
    assert g is not None and len(g) > 0
    map_lanes = {
        t for t, layer in zip(rec.metric.map.tokens, rec.metric.map.layers) if layer in ("LANE", "LANE_CONNECTOR")
    }
    assert map_lanes <= set(g.tokens)  # the whole map, not radius-filtered
    for tok, poly, base in zip(g.tokens, g.polygons, g.baselines):
        assert base.shape[0] >= 3 and base.shape[1] == 2, tok
        assert np.all(np.linalg.norm(np.diff(base, axis=0), axis=1) <= 1.0 + 1e-9), tok  # ~1 m spacing
        inside = shapely.contains_xy(shapely.buffer(shapely.Polygon(poly), 1e-6), base[:, 0], base[:, 1])
        assert inside.all(), tok
    assert np.all(g.speed_limits == DEFAULT_SPEED_LIMIT_MPS)  # PDM-Closed's fallback 15 m/s
    if family == "intersection":
        assert len(g.intersections) == 1 and {"lc_ego_straight", "lc_cross"} <= set(g.tokens)


@pytest.mark.parametrize("family", ["lead_braking", "overtake_oncoming", "intersection", "multilane_lane_change"])
def test_idm_vehicles_follow_the_lanes(family):
    """Ego-free reactive rollout: every moving vehicle stays on a lane baseline, heading along it, and moves."""
    rec = generate_scene(family, 0, 1)
    g = rec.lane_graph
    w = ReactiveWorld(rec.metric, g)
    tokens, poses, sizes, vels = w.vehicles
    assert tokens
    roll = simulate_idm(tokens, poses, sizes, vels, None, w.ego_box, w.lane_map, w.cfg)
    lines = [shapely.LineString(b) for b in g.baselines]
    moved = 0
    for i, tok in enumerate(roll.tokens):
        p = roll.poses[i][roll.present[i]]
        if np.hypot(*vels[tokens.index(tok)]) < 1.0:
            continue  # parked / slow blockers are driven open loop or barely move
        pts = shapely.points(p[:, :2])
        d = np.min([shapely.distance(pts, ln) for ln in lines], axis=0)
        assert d.max() < 0.3, (tok, float(d.max()))
        # heading along the baseline it is on
        j = int(np.argmin([shapely.distance(pts[-1], ln) for ln in lines]))
        ln = lines[j]
        s = ln.project(pts[-1])
        a, b = ln.interpolate(max(s - 0.5, 0.0)), ln.interpolate(min(s + 0.5, ln.length))
        lane_h = np.arctan2(b.y - a.y, b.x - a.x)
        assert abs(np.angle(np.exp(1j * (p[-1, 2] - lane_h)))) < 0.2, tok
        moved += np.linalg.norm(p[-1, :2] - p[0, :2]) > 3.0
    assert moved >= 1


@pytest.mark.parametrize("family", ["narrow_curve", "pedestrian_crossing", "lead_braking"])
def test_reactive_epdms_runs_on_synthetic_scenes(family):
    rec = generate_scene(family, 0, 0)
    s = score_candidates_v2_reactive(rec.metric, rec.metric.v2.human_trajectory[None], 0.5, rec.lane_graph)
    assert np.isfinite(s.score).all() and s.score[0] > 0.0


def test_suite_writes_the_lane_graph_only_when_asked(tmp_path):
    plain, with_graph = str(tmp_path / "plain"), str(tmp_path / "graph")
    generate_suite(plain, 2, seed=5, progress=False)
    generate_suite(with_graph, 2, seed=5, progress=False, lane_graph=True)
    for a, b in zip(list_scene_files(plain), list_scene_files(with_graph)):
        ra, rb = load_scene(a, with_sensors=False), load_scene(b, with_sensors=False)
        assert ra.lane_graph is None and rb.lane_graph is not None and len(rb.lane_graph) > 0
        np.testing.assert_array_equal(ra.metric.reference, rb.metric.reference)
