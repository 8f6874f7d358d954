"""NAVSIM v2 metric caches through the adapter: red lights, ego history, human trajectory, scene type.

The full parity (real NAVSIM v2.2 MetricCache -> adapter -> our EPDMS = NAVSIM's pdm_score on 22 scenes x 49
candidates) is ``dev/navsim_parity/v2_adapter/check_v2_adapter.py`` (needs NAVSIM v2.2 checkouts); these tests
check the conversion pieces with duck-typed stand-ins, without NAVSIM."""

from types import SimpleNamespace as NS

import numpy as np

from navsim_drivedpo.common.vehicle import footprint_round_trip
from navsim_drivedpo.integrations import navsim_adapter as na
from navsim_drivedpo.scenes.metric_scene import NUM_OBS_STEPS


def _state(t_us, x, y, h, vx, vy, ax, ay):
    return NS(
        time_point=NS(time_us=t_us),
        rear_axle=NS(x=x, y=y, heading=h),
        dynamic_car_state=NS(rear_axle_velocity_2d=NS(x=vx, y=vy), rear_axle_acceleration_2d=NS(x=ax, y=ay)),
    )


def _mc(states, human=None, scene_type="ORIGINAL", tl=None):
    return NS(
        past_human_trajectory=NS(get_sampled_trajectory=lambda: states),
        human_trajectory=None if human is None else NS(poses=human),
        scene_type=NS(name=scene_type),
        observation=NS(_occupancy_maps_tl=tl or []),
    )


def test_v1_and_v2_caches_told_apart():
    assert na.is_v2_metric_cache(_mc([]))
    assert not na.is_v2_metric_cache(NS(observation=None, ego_state=None))


def test_red_lights_per_step_from_the_traffic_light_maps():
    tl = [(["red_light_lc1", "red_light_lc2"], None)] * 5 + [([], None)] * 5 + [(["red_light_lc9"], None)] * 31
    red = na._red_lights_v2(NS(_occupancy_maps_tl=tl), NUM_OBS_STEPS)
    assert len(red) == NUM_OBS_STEPS
    assert red[0] == red[4] == ["lc1", "lc2"] and red[5] == [] and red[10] == red[40] == ["lc9"]
    assert red[41] == [] and red[50] == []  # beyond the 41 maps of a v2.2 observation
    assert na._red_lights_v2(NS(), 3) == [[], [], []]  # a cache without traffic-light maps


def test_v2_block_from_the_past_trajectory():
    t0 = 1_000_000_000
    xs, ys, hs = np.array([3.1e5, 3.1e5 + 4.0]), np.array([4.0e6, 4.0e6 + 0.5]), np.array([0.3, 0.31])
    states = [_state(t0 + 500000 * k, xs[k], ys[k], hs[k], 8.0 + k, 0.1, 0.5, -0.25) for k in range(2)]
    human = np.arange(24, dtype=np.float64).reshape(8, 3)
    b = na._v2_block(_mc(states, human))
    assert b.ego_history.shape == (2, 8) and not b.synthetic and b.previous_states is None
    np.testing.assert_array_equal(b.ego_history[:, 0], [t0, t0 + 500000])
    np.testing.assert_array_equal(b.ego_history[:, 3], hs)
    np.testing.assert_array_equal(b.ego_history[:, 4:], [[8.0, 0.1, 0.5, -0.25], [9.0, 0.1, 0.5, -0.25]])
    # rear axles are stored so that the footprint round trip gives NAVSIM's values back
    rx, ry = footprint_round_trip(b.ego_history[:, 1], b.ego_history[:, 2], b.ego_history[:, 3])
    assert np.max(np.abs(rx - xs)) <= 1e-9 and np.max(np.abs(ry - ys)) <= 1e-9
    np.testing.assert_array_equal(b.human_trajectory, human)
    syn = na._v2_block(_mc(states, None, "SYNTHETIC"))
    assert syn.synthetic and syn.human_trajectory is None and not syn.has_human
    empty = na._v2_block(_mc([]))
    assert empty.ego_history.shape == (0, 8)  # no past trajectory: HC = 1, as NAVSIM
