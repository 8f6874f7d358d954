"""``drivedpo scenes export-navsim`` writes a dataset that NAVSIM v1.1 itself reads: its SceneLoader (all sensors),
nuPlan's GPKG map API and NAVSIM's MetricCacheProcessor (PDM-Closed on the map). Needs the real NAVSIM v1.1 +
nuplan-devkit (DRIVEDPO_NAVSIM_ROOT / DRIVEDPO_NUPLAN_ROOT, see README) and geopandas / pyogrio; skipped otherwise.
The full walk-through (NAVSIM's four scripts) is dev/navsim_e2e/run_walkthrough.sh."""

import os
from pathlib import Path

import numpy as np
import pytest
import shapely

from navsim_drivedpo.cli.main import main as drivedpo
from navsim_drivedpo.common.dataclasses import USING_NAVSIM
from navsim_drivedpo.integrations.openscene_map import LOCATIONS

pytestmark = [
    pytest.mark.navsim,
    pytest.mark.skipif(not USING_NAVSIM, reason="NAVSIM v1.1 not importable (set DRIVEDPO_NAVSIM_ROOT, see README)"),
]


def _navsim_root() -> str:
    import navsim

    return str(Path(navsim.__file__).resolve().parents[1])


def test_tiny_dataset_reads_back_through_navsim(tmp_path, monkeypatch):
    pytest.importorskip("geopandas")
    pytest.importorskip("pyogrio")
    out = tmp_path / "data"
    argv = ["scenes", "export-navsim", "--out", str(out), "--navsim-root", _navsim_root(), "--no-split-configs"]
    assert drivedpo(argv + ["--families", "lead_braking", "intersection", "--val", "0", "--test", "0"]) == 0
    for loc, version in LOCATIONS.items():
        assert (out / "maps" / loc / version / "map.gpkg").is_file()

    from nuplan.common.maps.maps_datatypes import SemanticMapLayer
    from nuplan.common.maps.nuplan_map.map_factory import get_maps_api

    from navsim.common.dataclasses import SceneFilter, SensorConfig
    from navsim.common.dataloader import SceneLoader
    from navsim.planning.metric_caching.metric_cache_processor import MetricCacheProcessor
    from navsim.planning.scenario_builder.navsim_scenario import NavSimScenario

    maps = str(out / "maps")
    monkeypatch.setattr("navsim.common.dataclasses.NUPLAN_MAPS_ROOT", maps)
    split = "e2e_tiny_trainval"
    loader = SceneLoader(
        out / "navsim_logs" / split,
        out / "sensor_blobs" / split,
        SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1),
        SensorConfig.build_all_sensors(include=[3]),
    )
    assert len(loader) == 2
    processor = MetricCacheProcessor(cache_path=str(tmp_path / "metric_cache"), force_feature_computation=True)
    for token in loader.tokens:
        scene = loader.get_scene_from_token(token)
        frame = scene.frames[3]
        assert frame.lidar.lidar_pc.shape[0] == 6 and frame.lidar.lidar_pc.shape[1] > 1000
        assert frame.cameras.cam_f0.image.shape == (270, 480, 3)
        assert scene.get_future_trajectory().poses.shape == (10, 3)
        map_api = get_maps_api(maps, "nuplan-maps-v1.0", scene.scene_metadata.map_name)
        for rb in frame.roadblock_ids:
            block = map_api.get_map_object(rb, SemanticMapLayer.ROADBLOCK) or map_api.get_map_object(
                rb, SemanticMapLayer.ROADBLOCK_CONNECTOR
            )
            assert block is not None and block.interior_edges
        entry = processor.compute_metric_cache(NavSimScenario(scene, map_root=maps, map_version="nuplan-maps-v1.0"))
        assert os.path.isfile(entry.file_name)
        planner = processor._pdm_closed
        assert planner._centerline.length > 150.0  # the route's lanes are linked (merged pieces, connectors)
        ego = shapely.Point(*np.asarray(scene.frames[3].ego_status.ego_pose[:2]))
        assert planner._drivable_area_map.intersects(ego)  # the ego stands on the drivable area
