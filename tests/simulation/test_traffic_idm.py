"""Reactive IDM traffic (simulation/traffic_idm.py): NAVSIM v2.2 behaviour on hand-made lanes.

Parity with the real NAVSIM IDM worlds is tested in tests/scoring/test_epdms_reactive_parity.py; these check
the rules one at a time.
"""

import math

import numpy as np
import pytest

from navsim_drivedpo.scenes.lane_graph import LaneGraph
from navsim_drivedpo.simulation.traffic_idm import IDMConfig, LaneMap, Path, box_polygon, simulate_idm


def _graph(speed_limit=np.nan):
    # one east-bound lane, y in [-2, 2], x in [-50, 250]; baseline every 1 m
    xs = np.arange(-50.0, 251.0, 1.0)
    base = np.stack([xs, np.zeros_like(xs)], axis=1)
    poly = np.array([[-50.0, -2.0], [250.0, -2.0], [250.0, 2.0], [-50.0, 2.0]])
    return LaneGraph(["lane"], ["LANE"], [poly], [base], np.array([speed_limit]), [])


def _ego_states(x0, speed, y=0.0, n=41):
    s = np.zeros((n, 11))
    s[:, 0] = x0 + speed * 0.1 * np.arange(n)
    s[:, 1] = y
    s[:, 3] = speed
    return s


def _ego_box(x, y=0.0):
    return np.asarray(box_polygon(x + 1.461, y, 0.0, 5.176, 2.297).exterior.coords)[:4]


def _run(veh_poses, veh_vel, ego_x, ego_speed, graph=None, ego_y=0.0, cfg=IDMConfig()):
    V = len(veh_poses)
    tokens = [f"veh{i}" for i in range(V)]
    sizes = np.tile([4.8, 2.0, 1.7], (V, 1))
    lm = LaneMap(graph if graph is not None else _graph())
    return simulate_idm(
        tokens,
        np.array(veh_poses, float),
        sizes,
        np.array(veh_vel, float),
        _ego_states(ego_x, ego_speed, ego_y),
        _ego_box(ego_x, ego_y),
        lm,
        cfg,
    )


def test_free_road_one_euler_step():
    roll = _run([[0.0, 0.5, 0.0]], [[8.0, 0.0]], ego_x=-40.0, ego_speed=0.0, ego_y=-30.0)
    assert roll.idm.all()
    # snapped onto the baseline (y = 0); path end at x = 249, progress 299 (nuPlan drops the last baseline point)
    assert roll.poses[0, 1, 1] == 0.0
    p0, v = 50.0, 8.0
    gap = (299.0 - p0) - 2.4
    s_star = 1.0 + v * 1.5 + v * v / (2 * math.sqrt(2.0))
    a = 1.0 * (1 - (v / 10.0) ** 4 - (s_star / gap) ** 2)
    v1 = v + 0.1 * min(max(-2.0, a), 1.0)
    assert roll.poses[0, 1, 0] == pytest.approx(0.8, abs=1e-12)  # progress += 0.1 * v
    assert roll.velocities[0, 1, 0] == pytest.approx(v1, abs=1e-12)


def test_speed_limit_becomes_target_velocity():
    free = _run([[0.0, 0.0, 0.0]], [[12.0, 0.0]], ego_x=-40.0, ego_speed=0.0, ego_y=-30.0)
    lim = _run([[0.0, 0.0, 0.0]], [[12.0, 0.0]], ego_x=-40.0, ego_speed=0.0, ego_y=-30.0, graph=_graph(6.0))
    assert lim.velocities[0, 40, 0] < free.velocities[0, 40, 0]


def test_follower_reacts_to_a_stopped_ego():
    # vehicle 15 m behind the ego in the same lane; a stopped ego makes it brake, a fast ego does not
    stopped = _run([[-15.0, 0.0, 0.0]], [[8.0, 0.0]], ego_x=0.0, ego_speed=0.0)
    fast = _run([[-15.0, 0.0, 0.0]], [[8.0, 0.0]], ego_x=0.0, ego_speed=15.0)
    vs, vf = stopped.velocities[0, 1:, 0], fast.velocities[0, 1:, 0]
    assert vs[-1] < 1.0 and vf[-1] > 5.0
    assert np.all(np.diff(stopped.poses[0, 1:, 0]) >= 0.0)  # never backwards
    assert np.all(np.diff(vs) <= 0.0)  # braking from the first step (the lead is the ego's box)


def test_vehicle_touching_the_ego_is_not_an_idm_agent():
    roll = _run([[3.0, 0.0, 0.0]], [[0.0, 0.0]], ego_x=0.0, ego_speed=0.0)
    assert not roll.idm[0]
    assert roll.present[0, 0] and not roll.present[0, 1:].any()  # in a lane: not re-added as parked


def test_parked_vehicle_off_lane_is_kept_open_loop():
    roll = _run([[20.0, 10.0, 0.3], [40.0, 10.0, 0.0]], [[0.0, 0.0], [5.0, 0.0]], ego_x=0.0, ego_speed=5.0)
    assert not roll.idm.any()
    assert roll.present[0].all() and roll.parked[0, 1:].all()
    np.testing.assert_array_equal(roll.poses[0, 1:], np.tile([20.0, 10.0, 0.3], (40, 1)))
    assert not roll.present[1, 1:].any()  # moving and off the lanes: dropped


def test_vehicle_beyond_radius_is_removed():
    roll = _run([[150.0, 0.0, 0.0]], [[5.0, 0.0]], ego_x=0.0, ego_speed=0.0)
    assert roll.idm[0] and not roll.present[0, 1:].any()


def test_path_drops_last_waypoint_and_interpolates():
    p = Path(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
    assert p.end == 2.0
    np.testing.assert_allclose(p.states_at([1.5])[0], [1.5, 1.5, 0.0, 0.0])
    with pytest.raises(ValueError):
        Path(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
