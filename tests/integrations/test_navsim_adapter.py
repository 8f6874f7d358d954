"""NAVSIM metric-cache adapter. Tests that need NAVSIM v1.1 + nuPlan run only when both are importable
(set DRIVEDPO_NAVSIM_ROOT / DRIVEDPO_NUPLAN_ROOT to the checkout folders); otherwise they skip."""

import dataclasses
import importlib
import json
import os
import sys

import numpy as np
import pytest

from navsim_drivedpo.integrations import navsim_adapter as na

HERE = os.path.dirname(__file__)
FIX = os.path.join(HERE, "..", "fixtures")
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
DISCRETE = ("nc", "dac", "ddc", "ttc", "c")


def _navsim_available() -> bool:
    try:
        na._ensure_navsim()
        return True
    except ImportError:
        return False


NAVSIM = _navsim_available()
needs_navsim = pytest.mark.skipif(
    not NAVSIM,
    reason="NAVSIM v1.1 + nuplan-devkit not importable (set DRIVEDPO_NAVSIM_ROOT and "
    "DRIVEDPO_NUPLAN_ROOT to the checkouts, see dev/navsim_parity/README.md)",
)


def test_metadata_csv_layout(tmp_path):
    cache = tmp_path / "metric_cache"
    files = []
    for log, tok in (("log_a", "tok1"), ("log_b", "tok2")):
        p = cache / log / "unknown" / tok / "metric_cache.pkl"
        p.parent.mkdir(parents=True)
        p.write_bytes(b"")
        files.append(str(p))
    (cache / "metadata").mkdir()
    (cache / "metadata" / "metric_cache_metadata_node_0.csv").write_text("file_name\n" + "\n".join(files) + "\n")
    assert na.metric_cache_paths(str(cache)) == [("tok1", files[0]), ("tok2", files[1])]
    os.remove(cache / "metadata" / "metric_cache_metadata_node_0.csv")
    assert [t for t, _ in na.metric_cache_paths(str(cache))] == ["tok1", "tok2"]  # glob fallback


@pytest.mark.skipif(NAVSIM, reason="NAVSIM is importable here")
def test_clear_error_without_navsim(tmp_path):
    with pytest.raises(ImportError, match="DRIVEDPO_NAVSIM_ROOT"):
        na.load_metric_cache(str(tmp_path / "metric_cache.pkl"))


def test_scene_passthrough():
    from navsim_drivedpo.common import dataclasses as nd

    md = nd.SceneMetadata(
        log_name="l", scene_token="s", map_name="m", initial_token="t", num_history_frames=1, num_future_frames=0
    )
    ann = nd.Annotations(np.zeros((0, 7)), [], np.zeros((0, 3)), [], [])
    st = nd.EgoStatus(
        ego_pose=np.zeros(3),
        ego_velocity=np.zeros(2, np.float32),
        ego_acceleration=np.zeros(2, np.float32),
        driving_command=np.array([0, 1, 0, 0]),
        in_global_frame=True,
    )
    scene = nd.Scene(
        scene_metadata=md,
        map_api=None,
        frames=[
            nd.Frame(
                token="t",
                timestamp=0,
                roadblock_ids=[],
                traffic_lights=[],
                annotations=ann,
                ego_status=st,
                lidar=nd.Lidar(None),
                cameras=nd.empty_cameras(),
            )
        ],
    )
    assert na.scene_from_navsim(scene) is scene
    ai = nd.AgentInput([st], [nd.empty_cameras()], [nd.Lidar(None)])
    assert na.agent_input_from_navsim(ai) is ai


@needs_navsim
@pytest.mark.parametrize(
    "name", ["straight_3lane_lead", "overlap_at_t0", "objects_mid_horizon", "red_light_ahead", "static_objects_nc_half"]
)
def test_real_metric_cache_through_adapter(name, tmp_path):
    """A real NAVSIM MetricCache (NAVSIM's PDM-Closed trajectory, NAVSIM's own dump()) read by our adapter
    scores like NAVSIM's pdm_score (fixture) and like our JSON import of the same scene."""
    sys.path.insert(0, os.path.join(REPO, "dev", "navsim_parity"))
    mk = importlib.import_module("make_pdm_closed_fixtures")
    nfj = importlib.import_module("navsim_from_json")
    from navsim.planning.metric_caching.metric_cache import MetricCache

    from navsim_drivedpo.scenes.scene_json import load_scene_json
    from navsim_drivedpo.scoring import score_candidates

    path = os.path.join(FIX, "scenes_json", name + ".json")
    if not os.path.exists(path):
        path = os.path.join(FIX, "pdm_closed", "scenes", name + ".json")
    scene = nfj.load_scene(path)
    traj, det = mk.run_navsim_pdm_closed(scene)
    ego = nfj.build_ego_state(scene, nfj.vehicle_parameters_from_json(scene))
    file = tmp_path / "log_x" / "unknown" / name / "metric_cache.pkl"
    file.parent.mkdir(parents=True)
    MetricCache(
        file,
        traj,
        ego,
        nfj.build_observation(scene),
        nfj.build_centerline(scene),
        [str(t) for t in scene["route"]["lane_ids"]],
        nfj.build_drivable_area_map(scene, ego),
    ).dump()
    ms = na.load_metric_cache(str(file))
    assert ms.token == name and ms.log_name == "log_x" and ms.reference.shape == (51, 8)
    fx = np.load(os.path.join(FIX, "pdm_closed", name + ".npz"))
    cands = np.load(os.path.join(FIX, "navsim", "candidates_small.npy"))
    got = score_candidates(ms, cands, float(fx["pdms_interval"]))
    for k in DISCRETE:
        assert np.array_equal(getattr(got, k), fx["pdms_" + k]), f"{name}: {k}"
    for k in ("ep", "score"):
        assert np.abs(getattr(got, k) - fx["pdms_" + k]).max() <= 1e-6, f"{name}: {k}"
    js = load_scene_json(path)
    js = dataclasses.replace(js, reference=np.pad(det["state_array"][:, :3], ((0, 0), (0, 5))))
    ours = score_candidates(js, cands, float(fx["pdms_interval"]))
    for k in DISCRETE + ("ep", "score", "progress_raw"):
        np.testing.assert_array_equal(getattr(got, k), getattr(ours, k), err_msg=f"{name}: adapter vs JSON import, {k}")
    # fields: map, route, centreline, ego exactly; object geometry to ~1e-9 m (recovered from box polygons)
    assert ms.map.tokens == js.map.tokens and ms.map.layers == js.map.layers
    assert set(ms.route_lane_ids) == set(js.route_lane_ids)
    np.testing.assert_array_equal(ms.centerline, js.centerline)
    np.testing.assert_array_equal(ms.ego.velocity, js.ego.velocity)
    assert sorted(ms.objects.tokens) == sorted(js.objects.tokens)
    for i, t in enumerate(js.objects.tokens):
        j = ms.objects.tokens.index(t)
        assert np.array_equal(ms.objects.present[j], js.objects.present[i])
        m = js.objects.present[i]
        np.testing.assert_allclose(ms.objects.poses[j, m], js.objects.poses[i, m], atol=1e-8, rtol=0)
        np.testing.assert_array_equal(ms.objects.sizes[j], js.objects.sizes[i])
    # and the planner on the adapted scene reproduces NAVSIM's cached plan
    from navsim_drivedpo.planning.pdm_closed import plan_pdm_closed

    with open(path) as fh:
        cur = {o["token"] for o in json.load(fh)["tracked_objects"]["frames"][0]}
    plan = plan_pdm_closed(
        dataclasses.replace(ms, red_light_lane_connectors=js.red_light_lane_connectors),
        current_mask=np.array([t in cur for t in ms.objects.tokens]),
    )
    assert np.hypot(*(plan[:, :2] - fx["trajectory"][:, :2]).T).max() <= 0.01
