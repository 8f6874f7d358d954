import filecmp
import json

import numpy as np
import pytest
import shapely

from navsim_drivedpo.cli import main
from navsim_drivedpo.synthetic.families import FAMILIES
from navsim_drivedpo.synthetic.generator import generate_scene, generate_suite


def _ego_local(m, xy):
    x0, y0, h = m.ego.rear_axle
    c, s = np.cos(h), np.sin(h)
    d = xy - np.array([x0, y0])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


@pytest.mark.slow
def test_same_seed_same_files(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    generate_suite(str(a), 12, seed=5, progress=False)
    generate_suite(str(b), 12, seed=5, progress=False)
    ma = json.load(open(a / "manifest.json"))
    mb = json.load(open(b / "manifest.json"))
    assert ma == mb
    for e in ma["scenes"]:
        assert filecmp.cmp(a / e["file"], b / e["file"], shallow=False)
    c = tmp_path / "c"
    generate_suite(str(c), 12, seed=6, progress=False)
    mc = json.load(open(c / "manifest.json"))
    assert {e["token"] for e in mc["scenes"]}.isdisjoint({e["token"] for e in ma["scenes"]})


@pytest.mark.slow
def test_every_family_is_valid_navsim_shaped():
    for fam in FAMILIES:
        rec = generate_scene(fam, 1, 0)
        m, s = rec.metric, rec.scene
        assert len(s.frames) == 14 and s.scene_metadata.num_history_frames == 4
        assert s.frames[3].token == m.token
        pc = s.frames[3].lidar.lidar_pc
        assert pc.shape[0] == 6 and pc.shape[1] > 1000 and pc.dtype == np.float32
        assert np.all(np.isfinite(pc))
        cmd = s.frames[3].ego_status.driving_command
        assert cmd.sum() == 1
        # human trajectory: ego frame, moving forward, 8 poses at 0.5 s
        assert m.human_trajectory.shape == (8, 3) and m.human_trajectory[-1, 0] >= 0
        # reference starts at the ego pose and covers 5 s
        assert m.reference.shape == (51, 8)
        np.testing.assert_allclose(m.reference[0, :2], m.ego.rear_axle[:2])
        assert set(m.route_lane_ids) & set(m.map.tokens)  # route lanes may extend beyond the 100 m map
        assert m.map.layers.count("ROADBLOCK") >= 1


def _first_present(objs, tok):
    i = objs.tokens.index(tok)
    return i


@pytest.mark.parametrize("index", range(4))
def test_lead_braking_lead_stops_within_constant_speed_reach(index):
    m = generate_scene("lead_braking", 2, index).metric
    i = m.objects.tokens.index("lead")
    lead_local = _ego_local(m, m.objects.poses[i, :, :2])
    # lead is ahead in the ego lane and ends (nearly) stopped
    assert lead_local[0, 0] > 0 and abs(lead_local[0, 1]) < 1.0
    assert np.linalg.norm(m.objects.velocities[i, 40]) < 1.0  # stopped by 4 s
    # keeping the current speed for 4 s would overrun the lead's 4 s position (rear-end)
    v0 = m.ego.velocity[0]
    ego_front_cv = v0 * 4.0 + 4.049
    lead_rear_4s = lead_local[40, 0] - m.objects.sizes[i, 0] / 2
    assert ego_front_cv > lead_rear_4s
    # the human does not: it stays behind the lead
    assert m.human_trajectory[-1, 0] + 4.049 < lead_rear_4s


@pytest.mark.parametrize("index", range(4))
def test_overtaking_has_oncoming_traffic_in_passing_lane(index):
    m = generate_scene("overtake_oncoming", 3, index).metric
    onc = [i for i, t in enumerate(m.objects.tokens) if t.startswith("opp_oncoming")]
    assert onc, "no oncoming vehicle"
    w = m.extra["promises"]["passing_lateral"]
    h0 = m.ego.rear_axle[2]
    found = False
    for i in onc:
        loc = _ego_local(m, m.objects.poses[i, :, :2])
        rel_h = np.arctan2(np.sin(m.objects.poses[i, 0, 2] - h0), np.cos(m.objects.poses[i, 0, 2] - h0))
        if abs(loc[0, 1] - w) < 0.5 and abs(abs(rel_h) - np.pi) < 0.2:
            found = True
    assert found
    blocker = m.objects.tokens.index("blocker")
    loc = _ego_local(m, m.objects.poses[blocker, :1, :2])[0]
    assert 10 < loc[0] < 50 and abs(loc[1]) < 0.6


def test_narrow_curve_leaves_road_with_small_lateral_offset():
    m = generate_scene("narrow_curve", 4, 0).metric
    w = m.extra["promises"]["lane_width"]
    assert w < 3.5
    drivable = shapely.union_all(
        [shapely.Polygon(e) for e, l in zip(m.map.exteriors, m.map.layers) if l == "ROADBLOCK"]
    )
    # ego box half width 1.1485: a lateral shift of (w/2 - 1.1485) + 0.2 puts a corner off-road
    x0, y0, h = m.ego.rear_axle
    shift = w / 2 - 1.1485 + 0.2
    nx, ny = -np.sin(h), np.cos(h)
    c, s = np.cos(h), np.sin(h)
    corner = np.array([x0 + 1.461 * c + 2.588 * c - 1.1485 * (-s), y0 + 1.461 * s + 2.588 * s - 1.1485 * c])
    assert shapely.contains_xy(drivable, *corner)
    assert not shapely.contains_xy(drivable, corner[0] - shift * nx, corner[1] - shift * ny)


@pytest.mark.slow
def test_intersection_has_crossing_traffic_and_lights():
    seen_red = seen_green = False
    for idx in range(8):
        rec = generate_scene("intersection", 5, idx)
        m = rec.metric
        assert "INTERSECTION" in m.map.layers and "LANE_CONNECTOR" in m.map.layers
        assert any(t.startswith("cross") for t in m.objects.tokens)
        red = m.red_light_lane_connectors[0]
        lights = rec.scene.frames[3].traffic_lights
        assert any(is_red for _, is_red in lights)
        if m.extra["promises"]["ego_red"]:
            seen_red = True
            assert "lc_ego_straight" in red
            # the human stops before the intersection
            x_in = m.extra["promises"]["intersection_x"][0]
            assert m.human_trajectory[-1, 0] + 4.049 < x_in
        else:
            seen_green = True
            assert "lc_cross" in red
    assert seen_red and seen_green


def test_pedestrian_crosses_in_front():
    m = generate_scene("pedestrian_crossing", 6, 0).metric
    i = m.objects.tokens.index("pedestrian")
    assert m.objects.types[i] == "PEDESTRIAN"
    loc = _ego_local(m, m.objects.poses[i, :, :2])
    assert np.ptp(loc[:, 1]) > 3.0  # walks across
    assert 10 < loc[0, 0] < 40


def test_lane_change_moves_one_lane():
    m = generate_scene("multilane_lane_change", 7, 0).metric
    lat = m.human_trajectory[-1, 1]
    assert 2.5 < abs(lat) < 4.5
    assert (lat > 0) == (m.extra["promises"]["direction"] == "left")


def test_cli_generate_and_show(tmp_path, capsys):
    out = str(tmp_path / "s")
    assert main(["scenes", "generate", "--out", out, "--n", "6", "--seed", "1", "--quiet"]) == 0
    assert main(["scenes", "show", out]) == 0
    txt = capsys.readouterr().out
    assert "total" in txt and "lead_braking" in txt
    assert main(["scenes", "generate", "--out", out, "--n", "2", "--families", "nope", "--quiet"]) == 2
