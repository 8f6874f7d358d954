"""Feature and target builders on synthetic scenes (NAVSIM AbstractFeatureBuilder / AbstractTargetBuilder API)."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from navsim_drivedpo.agent import (
    CameraFeatureBuilder,
    LidarFeatureBuilder,
    ScoreTargetBuilder,
    StatusFeatureBuilder,
    TrajectoryTargetBuilder,
    lidar_histogram,
)
from navsim_drivedpo.common.dataclasses import AgentInput, Camera, Cameras, CAMERA_NAMES


@pytest.mark.slow
def test_lidar_feature_matches_transfuser_histogram(records):
    ai = records[0].scene.get_agent_input()
    pc = ai.lidars[-1].lidar_pc
    full = LidarFeatureBuilder(256, 256).compute_features(ai)["lidar_feature"]
    assert full.shape == (1, 256, 256) and full.dtype == torch.float32
    # reference: NAVSIM Transfuser's splat written out directly
    pts = pc[:3].T
    pts = pts[pts[:, 2] < 100]
    above = pts[pts[:, 2] > 0.2]
    edges = np.linspace(-32, 32, 257)
    ref = np.minimum(np.histogramdd(above[:, :2], bins=(edges, edges))[0], 5) / 5
    np.testing.assert_array_equal(full[0].numpy(), ref.astype(np.float32))
    assert full.max() <= 1 and full.min() >= 0 and full.sum() > 0
    # the light 64x64 grid is the area average of the full grid (what the backbone does to 256x256 input)
    light = LidarFeatureBuilder(64, 64).compute_features(ai)["lidar_feature"]
    assert light.shape == (1, 64, 64)
    torch.testing.assert_close(light, F.interpolate(full[None], size=(64, 64), mode="area")[0])
    two = LidarFeatureBuilder(64, 64, channels=2).compute_features(ai)["lidar_feature"]
    assert two.shape == (2, 64, 64) and two[0].sum() > 0  # ground returns in channel 0
    assert LidarFeatureBuilder(64, 64).get_unique_name() != LidarFeatureBuilder(256, 256).get_unique_name()
    assert lidar_histogram(np.zeros((0, 3))).sum() == 0


def test_status_feature_order(records):
    ai = records[1].scene.get_agent_input()
    s = StatusFeatureBuilder().compute_features(ai)["status_feature"]
    cur = ai.ego_statuses[-1]
    expect = np.concatenate([cur.driving_command, cur.ego_velocity, cur.ego_acceleration]).astype(np.float32)
    assert s.shape == (8,) and s.dtype == torch.float32
    np.testing.assert_array_equal(s.numpy(), expect)


def _with_images(ai, h=1080, w=1920):
    rng = np.random.default_rng(0)
    cams = {n: Camera() for n in CAMERA_NAMES}
    for n, level in (("cam_l0", 50), ("cam_f0", 150), ("cam_r0", 250)):
        img = np.full((h, w, 3), level, np.uint8)
        img[:, :, 1] = rng.integers(0, 255, (h, w))
        cams[n] = Camera(image=img)
    return AgentInput(ai.ego_statuses, ai.cameras[:-1] + [Cameras(**cams)], ai.lidars)


def test_camera_feature(records):
    ai = records[0].scene.get_agent_input()
    ai = AgentInput(ai.ego_statuses, ai.cameras[:-1] + [Cameras(**{n: Camera() for n in CAMERA_NAMES})], ai.lidars)
    # empty cameras -> zeros / omitted / error
    z = CameraFeatureBuilder(64, 256).compute_features(ai)["camera_feature"]
    assert z.shape == (3, 64, 256) and float(z.abs().sum()) == 0.0
    assert CameraFeatureBuilder(64, 256, missing="omit").compute_features(ai) == {}
    with pytest.raises(ValueError, match="missing"):
        CameraFeatureBuilder(64, 256, missing="error").compute_features(ai)
    cam = CameraFeatureBuilder(256, 1024).compute_features(_with_images(ai))["camera_feature"]
    assert cam.shape == (3, 256, 1024) and cam.dtype == torch.float32
    assert 0.0 <= float(cam.min()) and float(cam.max()) <= 1.0
    # stitch order l0 | f0 | r0 (red channel levels 50, 150, 250): 1088 + 1920 + 1088 columns -> 272 + 480 + 272
    red = cam[0].mean(0).numpy() * 255
    assert abs(red[100] - 50) < 1 and abs(red[512] - 150) < 1 and abs(red[900] - 250) < 1
    # a smaller config resolution = the backbone's bilinear resize of the full-size (NAVSIM) feature
    small = CameraFeatureBuilder(64, 256).compute_features(_with_images(ai))["camera_feature"]
    torch.testing.assert_close(small, F.interpolate(cam[None], size=(64, 256), mode="bilinear", align_corners=False)[0])


def test_trajectory_targets(records):
    scene = records[2].scene
    human = scene.get_future_trajectory(8).poses
    t8 = TrajectoryTargetBuilder(8, 0.5).compute_targets(scene)
    assert set(t8) == {"trajectory"}
    np.testing.assert_allclose(t8["trajectory"].numpy(), human, atol=1e-5)
    t40 = TrajectoryTargetBuilder(40, 0.1).compute_targets(scene)
    assert t40["anchor_trajectory"].shape == (40, 3) and t40["anchor_trajectory"].dtype == torch.float32
    np.testing.assert_allclose(t40["anchor_trajectory"][4::5].numpy(), human, atol=1e-5)
    assert TrajectoryTargetBuilder(40, 0.1).get_unique_name() != TrajectoryTargetBuilder(8, 0.5).get_unique_name()


def test_score_targets(records, scores):
    b = ScoreTargetBuilder(64, source=scores, vocabulary_sha256="ab" * 32)
    out = b.compute_targets(records[0].scene)
    assert set(out) == {f"score_{k}" for k in ("nc", "dac", "ddc", "ep", "ttc", "c", "pdms")}
    assert all(v.shape == (64,) and v.dtype == torch.float32 for v in out.values())
    np.testing.assert_allclose(out["score_pdms"].numpy(), scores.get(records[0].metric.token)["pdms"], rtol=1e-6)
    assert b.get_unique_name() == "drivedpo_scores_" + "ab" * 6
    # a token the source lacks: KeyError naming the token
    other = ScoreTargetBuilder(64, source={}, vocabulary_sha256="x")
    with pytest.raises(KeyError, match=records[0].metric.token):
        other.compute_targets(records[0].scene)
    with pytest.raises(ValueError, match="64 anchors"):
        ScoreTargetBuilder(
            64, source={records[0].metric.token: {k: np.zeros(10) for k in ("nc", "dac", "ep", "ttc", "c")}}
        ).compute_targets(records[0].scene)
    # missing pdms is computed; missing required sub-score is an error
    row = {k: np.ones(64) for k in ("nc", "dac", "ep", "ttc", "c")}
    out = ScoreTargetBuilder(64, source={records[0].metric.token: row}).compute_targets(records[0].scene)
    assert "score_ddc" not in out and torch.allclose(out["score_pdms"], torch.ones(64))
    with pytest.raises(KeyError, match="'ttc'"):
        ScoreTargetBuilder(
            64, source={records[0].metric.token: {k: row[k] for k in ("nc", "dac", "ep", "c")}}
        ).compute_targets(records[0].scene)


def test_score_source_opened_lazily(records, scores):
    opened = []

    def opener(path):
        opened.append(path)
        return scores

    b = ScoreTargetBuilder(64, pdms_cache_path="/nonexistent/cache", opener=opener)
    assert opened == []
    assert b.get_unique_name().startswith("drivedpo_scores_")
    b.compute_targets(records[0].scene)
    b.compute_targets(records[1].scene)
    assert opened == ["/nonexistent/cache"]
    import pickle

    shipped = ScoreTargetBuilder(64, pdms_cache_path="/nonexistent/cache")
    shipped._source = scores  # as if opened
    assert pickle.loads(pickle.dumps(shipped))._source is None  # an open cache is not shipped to workers
