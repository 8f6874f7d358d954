"""A tiny two-stage split for NAVSIM v2.2's ``run_pdm_score.py``, on the logs of ``drivedpo scenes export-navsim
--version v2``.

NAVSIM v2.2's two-stage (pseudo closed-loop) evaluation scores original scenes (stage one) and synthetic follow-up
scenes (stage two), and combines them through the split's ``reactive_all_mapping``: ``[original token, previous
token, [[synthetic now, synthetic previous], ...]]``. This script writes, with NAVSIM v2.2's own classes
(``Scene.from_scene_dict_list``, ``Scene.save_to_disk``), so that the formats are NAVSIM's:

* ``OUT/navhard_two_stage/synthetic_scene_pickles/<scene token>.pkl`` (NAVSIM's default ``synthetic_scenes_path``):
  per test log and per perturbation, a synthetic pair. Synthetic "now" copies the log's 12-frame window whose
  current frame is frame 4 (the original "now" scene), synthetic "previous" the window of frame 3, with the ego
  moved ``--lateral`` metres to its left in every frame (the boxes of the other agents move with the ego frame, so
  they stay where they were in the world). 17-character tokens: NAVSIM's metric caching treats a 17-character token
  as synthetic. ``corresponding_original_scene`` is the final frame of the original scene it follows (NAVSIM's
  filter loads it through that token), ``corresponding_original_initial_token`` the original's current frame.
* ``OUT/navhard_two_stage/sensor_blobs/<log>/...`` (the default ``synthetic_sensor_path``): the current frame's
  cameras and LiDAR, copied from the original blobs (not re-rendered for the 0.3 m shift).
* the split ``e2e_tiny_two_stage`` (``data_split: e2e_tiny_test``, 4 history + 8 future frames, the two original
  scenes of each log in the mapping as ``tokens``) with ``include_synthetic_scenes: true``, the synthetic tokens as
  ``reactive_synthetic_initial_tokens`` and the ``reactive_all_mapping``, added to the NAVSIM copy.

**What this is not.** NAVSIM's synthetic scenes start where the stage-one trajectory ends, 4 s after the original's
current frame, with 4 s of future after that; the synthetic worlds stop 5 s after their current frame, so these
synthetic scenes are perturbed copies of the stage-one scenes at the *same* time and place. Their start points are
about one trajectory length from the stage-one endpoints, so NAVSIM's Gaussian weights (sigma^2 = 0.1 m^2)
underflow and its ``SceneAggregator`` falls back to uniform weights. The run checks that NAVSIM's two-stage script,
its reactive IDM traffic on the GPKG map, the synthetic-scene loading / metric caching and the agent work
together; its stage-two numbers do not measure closed-loop driving.

Run in the NAVSIM v2.2 environment (NAVSIM and nuPlan importable, NUPLAN_MAPS_ROOT set):

    python dev/navsim_e2e/make_two_stage_v2.py --data $OPENSCENE_DATA_ROOT --navsim-root $NAVSIM_DEVKIT_ROOT
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import pickle
import shutil
import sys
from pathlib import Path
from typing import List, Sequence

import numpy as np

SPLIT = "e2e_tiny_two_stage"
FILTER = """# dev/navsim_e2e/make_two_stage_v2.py: 12-frame original scenes (4 history + 8 future, 2 per log) and the
# synthetic pairs that follow them
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: 4
num_future_frames: 8
frame_interval: 1
has_route: true

max_scenes: null
log_names: null
tokens:  # the original scenes of the mapping (every stage-one token needs its pair for NAVSIM's EC)
{originals}
include_synthetic_scenes: true
synthetic_scene_tokens: null
non_reactive_synthetic_initial_tokens: []
reactive_synthetic_initial_tokens:
{tokens}
"""
SPLIT_YAML = """# dev/navsim_e2e/make_two_stage_v2.py: the tiny two-stage split (NAVSIM v2.2 run_pdm_score.py)
defaults:
  - scene_filter: {split}

data_split: {data_split}
reactive_all_mapping:
{mapping}
"""


def syn_token(*parts: str) -> str:
    """A 17-character hex token (NAVSIM v2.2: a synthetic scene's token length)."""
    return hashlib.sha1(":".join(("drivedpo-e2e-synthetic",) + parts).encode()).hexdigest()[:17]


def synthetic_scene(scene, name: str, lateral: float, original_final: str, original_initial: str):
    """A copy of NAVSIM ``scene`` with the ego ``lateral`` m to its left and 17-character tokens."""
    from navsim.common.dataclasses import SceneMetadata

    map_api, scene.map_api = scene.map_api, None
    s = copy.deepcopy(scene)
    scene.map_api = map_api
    cur = s.frames[s.scene_metadata.num_history_frames - 1].token
    for f in s.frames:
        pose = np.asarray(f.ego_status.ego_pose, np.float64).copy()
        pose[:2] += lateral * np.array([-np.sin(pose[2]), np.cos(pose[2])])
        f.ego_status.ego_pose = pose
        boxes = np.asarray(f.annotations.boxes, np.float64).copy()
        if len(boxes):
            boxes[:, 1] -= lateral  # the same world positions, seen from the moved ego
        f.annotations.boxes = boxes
        f.token = syn_token(name, f.token)
    md = s.scene_metadata
    s.scene_metadata = SceneMetadata(
        log_name=md.log_name,
        scene_token=syn_token(name, "scene", cur),
        map_name=md.map_name,
        initial_token=syn_token(name, cur),
        num_history_frames=md.num_history_frames,
        num_future_frames=md.num_future_frames,
        corresponding_original_scene=original_final,
        corresponding_original_initial_token=original_initial,
    )
    return s


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True, help="OPENSCENE_DATA_ROOT of drivedpo scenes export-navsim --version v2")
    ap.add_argument("--navsim-root", required=True, help="the COPY of NAVSIM v2.2 that holds the split configs")
    ap.add_argument("--source-split", default="e2e_tiny_test")
    ap.add_argument("--lateral", type=float, nargs="+", default=[0.3, -0.3], help="one synthetic pair per value")
    args = ap.parse_args(argv)

    from navsim.common.dataclasses import Scene, SensorConfig

    data = Path(args.data)
    logs = sorted((data / "navsim_logs" / args.source_split).glob("*.pkl"))
    sensors = data / "sensor_blobs" / args.source_split
    out_scenes = data / "navhard_two_stage" / "synthetic_scene_pickles"
    out_sensors = data / "navhard_two_stage" / "sensor_blobs"
    for d in (out_scenes, out_sensors):
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
    config = SensorConfig.build_all_sensors(include=[3])
    mapping: List[str] = []
    reactive: List[str] = []
    originals: List[str] = []
    for log in logs:
        frames = pickle.loads(log.read_bytes())

        def window(first: int):
            return Scene.from_scene_dict_list(frames[first : first + 12], sensors, 4, 8, config)

        prev, now = window(0), window(1)  # original scenes at frames 3 and 4 (their final frames 11, 12)
        pairs = []
        for lat in args.lateral:
            pair = []
            for orig in (now, prev):
                name = f"{lat:+.2f}"
                syn = synthetic_scene(orig, name, lat, orig.frames[-1].token, orig.frames[3].token)
                cur = syn.frames[3]
                src = orig.frames[3]
                for cam_name in ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0"):
                    cam = getattr(cur.cameras, cam_name)
                    if cam.image is None:
                        continue
                    rel = Path(syn.scene_metadata.log_name) / cam_name.upper() / f"{cur.token}.jpg"
                    (out_sensors / rel).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(sensors / getattr(src.cameras, cam_name).camera_path, out_sensors / rel)
                    cam.camera_path = rel
                if cur.lidar.lidar_pc is not None:
                    rel = Path(syn.scene_metadata.log_name) / "MergedPointCloud" / f"{cur.token}.pcd"
                    (out_sensors / rel).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(sensors / src.lidar.lidar_path, out_sensors / rel)
                    cur.lidar.lidar_path = rel
                syn.save_to_disk(out_scenes)
                pair.append(syn.scene_metadata.initial_token)
                reactive.append(syn.scene_metadata.initial_token)
            pairs.append(pair)
        now_t, prev_t = now.scene_metadata.initial_token, prev.scene_metadata.initial_token
        originals += [now_t, prev_t]
        mapping.append(f"- - '{now_t}'\n  - '{prev_t}'\n  - " + "\n    ".join(f"- ['{a}', '{b}']" for a, b in pairs))
        print(f"{log.stem}: now {now_t} prev {prev_t} -> synthetic pairs {pairs}", flush=True)
    cfg = Path(args.navsim_root) / "navsim/planning/script/config/common/train_test_split"
    (cfg / "scene_filter" / f"{SPLIT}.yaml").write_text(
        FILTER.format(
            tokens="\n".join(f"  - '{t}'" for t in reactive), originals="\n".join(f"  - '{t}'" for t in originals)
        )
    )
    (cfg / f"{SPLIT}.yaml").write_text(
        SPLIT_YAML.format(split=SPLIT, data_split=args.source_split, mapping="\n".join(mapping))
    )
    print(f"wrote {len(reactive)} synthetic scenes ({len(logs)} logs) to {out_scenes}; split {SPLIT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
