"""Writing a scene file (``*.scene.npz``): a :class:`~navsim_drivedpo.scenes.metric_scene.MetricScene`, the
NAVSIM-shaped sensor Scene and the optional lane graph packed into JSON header blocks and plain numeric arrays,
and the arrays written as a standard npz (layout: scenes/scene_file_layout.py, docs/scene_format.md)."""

from __future__ import annotations

import zipfile
from typing import Any, Dict, List

import numpy as np

from ..common import dataclasses as nd
from .lane_graph import LaneGraph
from .metric_scene import MetricScene
from .scene_file_layout import LANE_GRAPH_VERSION
from .v2_block import v2_block_to_json


def _ragged(arrays: List[np.ndarray], width: int, dtype) -> tuple:
    offsets = np.zeros(len(arrays) + 1, dtype=np.int64)
    for i, a in enumerate(arrays):
        offsets[i + 1] = offsets[i] + len(a)
    data = (
        np.concatenate([np.asarray(a, dtype=dtype).reshape(-1, width) for a in arrays], 0)
        if arrays
        else np.zeros((0, width), dtype)
    )
    return data, offsets


def pack_metric(m: MetricScene, arrays: Dict[str, np.ndarray]) -> Dict[str, Any]:
    arrays["ego_rear_axle"] = np.asarray(m.ego.rear_axle, np.float64)
    arrays["ego_velocity"] = np.asarray(m.ego.velocity, np.float64)
    arrays["ego_acceleration"] = np.asarray(m.ego.acceleration, np.float64)
    arrays["map_coords"], arrays["map_offsets"] = _ragged(m.map.exteriors, 2, np.float64)
    arrays["centerline"] = np.asarray(m.centerline, np.float64)
    arrays["obj_present"] = np.asarray(m.objects.present, bool)
    arrays["obj_poses"] = np.asarray(m.objects.poses, np.float64)
    arrays["obj_velocities"] = np.asarray(m.objects.velocities, np.float64)
    arrays["obj_sizes"] = np.asarray(m.objects.sizes, np.float64)
    arrays["reference"] = np.asarray(m.reference, np.float64)
    arrays["human_trajectory"] = np.asarray(m.human_trajectory, np.float64)
    return {
        "token": m.token,
        "log_name": m.log_name,
        "ego_time_us": int(m.ego.time_us),
        "map_tokens": list(m.map.tokens),
        "map_layers": list(m.map.layers),
        "map_roadblock_ids": list(m.map.roadblock_ids),
        "map_radius": float(m.map_radius),
        "route_lane_ids": list(m.route_lane_ids),
        "route_roadblock_ids": list(m.route_roadblock_ids),
        "obj_tokens": list(m.objects.tokens),
        "obj_types": list(m.objects.types),
        "red_light_lane_connectors": [list(x) for x in m.red_light_lane_connectors],
        "reference_origin": m.reference_origin,
        "family": m.family,
        "extra": m.extra,
        # optional NAVSIM v2 block (ego history, human trajectory, previous frame): the JSON form of
        # scenes/v2_block.py, validated on load by the same parser; absent in every file written before it
        **({"navsim_v2": v2_block_to_json(m.v2)} if m.v2 is not None else {}),
    }


def pack_scene(s: Any, arrays: Dict[str, np.ndarray]) -> Dict[str, Any]:
    md = s.scene_metadata
    frames = s.frames
    arrays["frame_ego_pose"] = np.array([f.ego_status.ego_pose for f in frames], np.float64)
    arrays["frame_ego_velocity"] = np.array([f.ego_status.ego_velocity for f in frames], np.float32)
    arrays["frame_ego_acceleration"] = np.array([f.ego_status.ego_acceleration for f in frames], np.float32)
    arrays["frame_driving_command"] = np.array([f.ego_status.driving_command for f in frames], np.int64)
    arrays["ann_boxes"], arrays["ann_offsets"] = _ragged([f.annotations.boxes for f in frames], 7, np.float64)
    arrays["ann_velocity"], _ = _ragged([f.annotations.velocity_3d for f in frames], 3, np.float64)
    lidar_frames = [i for i, f in enumerate(frames) if f.lidar is not None and f.lidar.lidar_pc is not None]
    for i in lidar_frames:
        arrays[f"lidar_{i}"] = np.asarray(frames[i].lidar.lidar_pc, np.float32)
    cams = []
    for i, f in enumerate(frames):
        for name in nd.CAMERA_NAMES:
            cam = getattr(f.cameras, name, None)
            if cam is not None and cam.image is not None:
                cams.append([i, name])
                arrays[f"cam_{i}_{name}_image"] = np.asarray(cam.image, np.uint8)
                for attr in ("sensor2lidar_rotation", "sensor2lidar_translation", "intrinsics"):
                    arrays[f"cam_{i}_{name}_{attr}"] = np.asarray(getattr(cam, attr), np.float64)
    return {
        "metadata": {
            k: getattr(md, k)
            for k in ("log_name", "scene_token", "map_name", "initial_token", "num_history_frames", "num_future_frames")
        },
        "frame_tokens": [f.token for f in frames],
        "frame_timestamps": [int(f.timestamp) for f in frames],
        "frame_roadblock_ids": [list(f.roadblock_ids) for f in frames],
        "frame_traffic_lights": [[[str(a), bool(b)] for a, b in f.traffic_lights] for f in frames],
        "ann_names": [list(f.annotations.names) for f in frames],
        "ann_instance_tokens": [list(f.annotations.instance_tokens) for f in frames],
        "ann_track_tokens": [list(f.annotations.track_tokens) for f in frames],
        "in_global_frame": [bool(f.ego_status.in_global_frame) for f in frames],
        "lidar_frames": lidar_frames,
        "cameras": cams,
    }


def pack_lane_graph(g: LaneGraph, arrays: Dict[str, np.ndarray]) -> Dict[str, Any]:
    """The ``lane_graph`` header block and its members: lane polygons and baselines as ragged (N, 2) float64
    arrays with (L + 1,) int64 offsets, speed limits (L,) float64 [m/s] (NaN = none), intersection rings."""
    arrays["lane_graph_polygon_coords"], arrays["lane_graph_polygon_offsets"] = _ragged(g.polygons, 2, np.float64)
    arrays["lane_graph_baseline_coords"], arrays["lane_graph_baseline_offsets"] = _ragged(g.baselines, 2, np.float64)
    arrays["lane_graph_speed_limits"] = np.asarray(g.speed_limits, np.float64).reshape(len(g.tokens))
    arrays["lane_graph_intersection_coords"], arrays["lane_graph_intersection_offsets"] = _ragged(
        g.intersections, 2, np.float64
    )
    return {"version": LANE_GRAPH_VERSION, "tokens": list(g.tokens), "layers": list(g.layers)}


def write_npz(fh, arrays: Dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with zlib level 1 (a standard npz; about 5x faster to write than level 6 for
    the camera images and LiDAR, at ~1.5x their size)."""
    with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True) as zf:
        for name, value in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
