"""``drivedpo scenes export-navsim --version v2``: the tiny dataset for NAVSIM v2.2's own scripts
(dev/navsim_e2e/run_walkthrough_v2.sh, docs/navsim_v2.md).

Without NAVSIM: the v2 split configs (SceneFilter's synthetic-scene fields, the adjacent-scene test filter) and the
traffic lights of the logs (map lane-connector ids). With geopandas / pyogrio: a 2-scene dataset is written and its
logs and sensors checked. With NAVSIM v2.2 importable (DRIVEDPO_NAVSIM_ROOT = a v2.2 copy, see
dev/navsim_e2e/README.md): v2.2's own SceneFilter / SceneLoader read it back, two adjacent scenes per test log."""

import hashlib
import importlib.util
import os
import pickle
import types
from pathlib import Path

import numpy as np
import pytest

from navsim_drivedpo.cli.main import main as drivedpo
from navsim_drivedpo.integrations import navsim_splits, openscene_logs
from navsim_drivedpo.integrations.openscene_map import LOCATION, LOCATIONS

DEV = Path(__file__).resolve().parents[2] / "dev" / "navsim_e2e"
LOG_SPLIT = navsim_splits.LOG_SPLIT


def _fake_navsim_root(tmp_path) -> Path:
    """A folder shaped like a NAVSIM copy: the log-split list and the train_test_split config folders."""
    root = tmp_path / "navsim_copy"
    (root / "navsim/planning/script/config/common/train_test_split/scene_filter").mkdir(parents=True)
    (root / LOG_SPLIT).parent.mkdir(parents=True)
    lines = []
    for key in ("train_logs", "val_logs", "test_logs"):
        lines.append(f"{key}:")
        lines += [f"  - '2021.01.01.00.00.00_veh-00_{key}_{i:05d}'" for i in range(4)]
    (root / LOG_SPLIT).write_text("\n".join(lines) + "\n")
    return root


def _yaml(path: Path):
    yaml = pytest.importorskip("yaml")
    return yaml.safe_load(path.read_text())


def test_v2_split_configs(tmp_path):
    root = _fake_navsim_root(tmp_path)
    d = root / "navsim/planning/script/config/common/train_test_split"
    written = navsim_splits.write_split_configs(str(root), "v2")
    assert len(written) == 4
    assert _yaml(d / "e2e_tiny_trainval.yaml")["defaults"] == [{"scene_filter": "e2e_tiny"}]
    assert _yaml(d / "e2e_tiny_test.yaml")["defaults"] == [{"scene_filter": "e2e_tiny_adjacent"}]
    train, test = _yaml(d / "scene_filter/e2e_tiny.yaml"), _yaml(d / "scene_filter/e2e_tiny_adjacent.yaml")
    assert (train["num_history_frames"], train["num_future_frames"]) == (4, 10)
    assert (test["num_history_frames"], test["num_future_frames"], test["frame_interval"]) == (4, 9, 1)
    for f in (train, test):
        assert f["include_synthetic_scenes"] is False
        # [] and not null: run_create_submission_pickle.py iterates reactive_tokens_stage_two (None for null)
        assert f["reactive_synthetic_initial_tokens"] == [] and f["non_reactive_synthetic_initial_tokens"] == []
    # v1.1 unchanged: one filter, 14-frame scenes, no v2 fields
    navsim_splits.write_split_configs(str(root), "v1.1")
    v1 = _yaml(d / "scene_filter/e2e_tiny.yaml")
    assert "include_synthetic_scenes" not in v1 and v1["num_future_frames"] == 10
    assert _yaml(d / "e2e_tiny_test.yaml")["defaults"] == [{"scene_filter": "e2e_tiny"}]


def test_traffic_lights_use_map_lane_connector_ids():
    frame = types.SimpleNamespace(token="f0", traffic_lights=[("lc_ego_straight", True), ("lc_cross", False)])
    lights = openscene_logs.traffic_lights
    assert lights(frame, None) == []  # v1.1: not scored, not written
    assert lights(frame, {"lc_ego_straight": 81, "lc_cross": 84}) == [(81, True), (84, False)]
    with pytest.raises(ValueError, match="frame f0: traffic_lights: 'lc_cross' is not a lane connector"):
        lights(frame, {"lc_ego_straight": 81})


def _write_dataset(tmp_path):
    pytest.importorskip("geopandas")
    pytest.importorskip("pyogrio")
    root = _fake_navsim_root(tmp_path)
    out = tmp_path / "data"
    argv = ["scenes", "export-navsim", "--out", str(out), "--navsim-root", str(root), "--version", "v2"]
    assert drivedpo(argv + ["--families", "intersection", "--val", "0", "--train", "1", "--test", "1"]) == 0
    return root, out


@pytest.mark.slow
def test_v2_dataset_logs_lights_and_fifth_frame_sensors(tmp_path):
    _, out = _write_dataset(tmp_path)
    import pyogrio

    gpkg = out / "maps" / LOCATION / LOCATIONS[LOCATION] / "map.gpkg"
    connectors = {int(f) for f in pyogrio.read_dataframe(gpkg, layer="lane_connectors", fid_as_index=True).index}
    for split in ("e2e_tiny_trainval", "e2e_tiny_test"):
        (log,) = sorted((out / "navsim_logs" / split).iterdir())
        frames = pickle.loads(log.read_bytes())
        assert len(frames) == 14
        lights = frames[3]["traffic_lights"]
        assert lights and all(isinstance(i, int) and isinstance(r, bool) for i, r in lights)
        assert {i for i, _ in lights} <= connectors
        assert any(r for _, r in lights)  # the intersection family has a red light in every frame
        blobs = out / "sensor_blobs" / split / log.stem
        for k in range(5):  # history frames + frame 4, the current frame of the log's second scene
            assert (blobs / "MergedPointCloud" / f"{frames[k]['token']}.pcd").is_file()
            assert (blobs / "CAM_F0" / f"{frames[k]['token']}.jpg").is_file()


def _sha256_tree(root: Path) -> dict:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in root.rglob("*")
        if p.is_file()
    }


@pytest.mark.slow
@pytest.mark.parametrize("version", ["v1.1", "v2"])
def test_export_is_reproducible_byte_for_byte(tmp_path, version):
    """The same options write the same files (pickles, sensor blobs, GPKG maps with their fixed timestamp)."""
    pytest.importorskip("geopandas")
    pytest.importorskip("pyogrio")
    trees = []
    for k in range(2):
        root = _fake_navsim_root(tmp_path / str(k))
        out = tmp_path / str(k) / "data"
        argv = ["scenes", "export-navsim", "--out", str(out), "--navsim-root", str(root), "--version", version]
        assert drivedpo(argv + ["--families", "intersection", "--val", "0", "--test", "0", "--no-split-configs"]) == 0
        trees.append(_sha256_tree(out))
    assert len(trees[0]) > 30 and trees[0] == trees[1]


def _navsim_v2():
    try:
        from navsim.common.dataclasses import SceneFilter
    except Exception:  # noqa: BLE001 - not importable: skip
        return None
    return SceneFilter if "include_synthetic_scenes" in getattr(SceneFilter, "__dataclass_fields__", {}) else None


@pytest.mark.navsim
def test_v2_dataset_reads_back_through_navsim_v2(tmp_path, monkeypatch):
    if _navsim_v2() is None:
        pytest.skip("NAVSIM v2.2 not importable (DRIVEDPO_NAVSIM_ROOT = a NAVSIM v2.2 copy, see dev/navsim_e2e)")
    root, out = _write_dataset(tmp_path)
    from navsim.common.dataclasses import SceneFilter, SensorConfig
    from navsim.common.dataloader import SceneLoader

    monkeypatch.setattr("navsim.common.dataclasses.NUPLAN_MAPS_ROOT", str(out / "maps"))
    d = root / "navsim/planning/script/config/common/train_test_split/scene_filter"
    for name, split, n in (("e2e_tiny", "e2e_tiny_trainval", 1), ("e2e_tiny_adjacent", "e2e_tiny_test", 2)):
        cfg = {k: v for k, v in _yaml(d / f"{name}.yaml").items() if not k.startswith("_")}
        loader = SceneLoader(
            data_path=out / "navsim_logs" / split,
            original_sensor_path=out / "sensor_blobs" / split,
            scene_filter=SceneFilter(**cfg),
            sensor_config=SensorConfig.build_all_sensors(include=[3]),
        )
        assert len(loader.tokens_stage_one) == n and loader.reactive_tokens_stage_two == []
        starts = []
        for token in loader.tokens_stage_one:
            scene = loader.get_scene_from_token(token)
            assert scene.frames[3].lidar.lidar_pc.shape[1] > 1000
            assert scene.frames[3].traffic_lights
            starts.append(scene.frames[3].timestamp)
        if n == 2:
            assert abs(np.diff(sorted(starts))[0] - 500_000) < 1  # adjacent: 0.5 s apart (EC pairs them)
    assert os.path.isdir(out / "maps")


@pytest.mark.navsim
def test_two_stage_split_reads_back_through_navsim_v2(tmp_path, monkeypatch):
    """dev/navsim_e2e/make_two_stage_v2.py: synthetic pairs that NAVSIM v2.2's SceneLoader loads as stage two."""
    if _navsim_v2() is None:
        pytest.skip("NAVSIM v2.2 not importable (DRIVEDPO_NAVSIM_ROOT = a NAVSIM v2.2 copy, see dev/navsim_e2e)")
    root, out = _write_dataset(tmp_path)
    monkeypatch.setattr("navsim.common.dataclasses.NUPLAN_MAPS_ROOT", str(out / "maps"))
    spec = importlib.util.spec_from_file_location("navsim_e2e_two_stage", DEV / "make_two_stage_v2.py")
    two = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(two)
    assert two.main(["--data", str(out), "--navsim-root", str(root)]) == 0

    from navsim.common.dataclasses import SceneFilter, SensorConfig
    from navsim.common.dataloader import SceneLoader

    cfg_dir = root / "navsim/planning/script/config/common/train_test_split"
    split = _yaml(cfg_dir / "e2e_tiny_two_stage.yaml")
    cfg = {k: v for k, v in _yaml(cfg_dir / "scene_filter/e2e_tiny_two_stage.yaml").items() if not k.startswith("_")}
    loader = SceneLoader(
        data_path=out / "navsim_logs" / split["data_split"],
        original_sensor_path=out / "sensor_blobs" / split["data_split"],
        scene_filter=SceneFilter(**cfg),
        synthetic_sensor_path=out / "navhard_two_stage" / "sensor_blobs",
        synthetic_scenes_path=out / "navhard_two_stage" / "synthetic_scene_pickles",
        sensor_config=SensorConfig.build_all_sensors(include=[3]),
    )
    ((now, prev, pairs),) = split["reactive_all_mapping"]
    assert sorted(loader.tokens_stage_one) == sorted([now, prev])
    synthetic = [t for pair in pairs for t in pair]
    assert len(synthetic) == 4 and all(len(t) == 17 for t in synthetic)  # NAVSIM: 17 characters = synthetic
    assert sorted(loader.reactive_tokens_stage_two) == sorted(synthetic)
    for syn, orig in ((pairs[0][0], now), (pairs[0][1], prev)):
        s, o = loader.get_scene_from_token(syn), loader.get_scene_from_token(orig)
        assert s.scene_metadata.corresponding_original_scene == o.frames[-1].token
        assert s.scene_metadata.corresponding_original_initial_token == orig
        ds = np.asarray(s.frames[3].ego_status.ego_pose[:2]) - np.asarray(o.frames[3].ego_status.ego_pose[:2])
        assert abs(np.hypot(*ds) - 0.3) < 1e-6  # the ego moved 0.3 m sideways
        assert s.frames[3].lidar.lidar_pc.shape[1] > 1000 and s.frames[3].cameras.cam_f0.image is not None
        agent_input = loader.get_agent_input_from_token(syn)
        assert agent_input.ego_statuses[-1].ego_pose.shape == (3,)


def test_v2_check_tools_follow_the_v2_metric_set():
    """check_parity.py (both versions) / compare_csv_v2.py compare NAVSIM's columns named by the metric sets; the
    CSV check's score is the v2 EPDMS without EC, and NAVSIM's (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16 with it."""
    from navsim_drivedpo.scoring.metric_sets import V1_1, V2

    tools = {}
    for name in ("check_parity", "compare_csv_v2"):
        spec = importlib.util.spec_from_file_location(f"navsim_e2e_{name}", DEV / f"{name}.py")
        tools[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(tools[name])
    assert dict(tools["compare_csv_v2"].METRICS) == V2.navsim_names
    assert dict(tools["check_parity"].METRICS["v2"]) == {**V2.navsim_names, "epdms": "score"}
    assert dict(tools["check_parity"].METRICS["v1.1"]) == {**V1_1.navsim_names, "pdms": "score"}
    rng = np.random.default_rng(0)
    score = tools["compare_csv_v2"].score_with_ec
    for _ in range(50):
        m = {k: float(rng.choice(V2.discrete_values[k])) if k != "ep" else float(rng.uniform()) for k in V2.names}
        assert score(m, float("nan")) == pytest.approx(float(V2.score(m)), abs=1e-15)
        ec = float(rng.integers(0, 2))
        prod = m["nc"] * m["dac"] * m["tlc"] * m["ddc"]
        weighted = 5 * m["ep"] + 5 * m["ttc"] + 2 * m["lk"] + 2 * m["hc"] + 2 * ec
        assert score(m, ec) == pytest.approx(prod * weighted / 16, abs=1e-15)
