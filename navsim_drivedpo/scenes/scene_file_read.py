"""Reading a scene file (``*.scene.npz``): the bounded npz reader (names, sizes and npy headers checked before
anything is decompressed) and the unpacking of validated header blocks and arrays into a
:class:`~navsim_drivedpo.scenes.metric_scene.MetricScene`, the NAVSIM-shaped sensor Scene and the lane graph."""

from __future__ import annotations

import io
import zipfile
from typing import Any, Dict, List

import numpy as np

from ..common import dataclasses as nd
from ..common.bounded_io import check_npy_header, read_regular_file
from ..common.errors import SceneFormatError
from .lane_graph import LaneGraph
from .metric_scene import EgoState, MapPolygons, MetricScene, TrackedObjects
from .scene_file_layout import (
    FIXED_MEMBERS,
    LANE_GRAPH_MEMBERS,
    MAX_HEADER_BYTES,
    MAX_SCENE_BYTES,
    MAX_SCENE_FILE_BYTES,
    SENSOR_MEMBER_RE,
    SENSOR_SCENE_MEMBERS,
)
from .v2_block import v2_block_from_json


def _member_header(path: str, zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str) -> None:
    """Check a member's npy header (dtype, shape) against its zip header's uncompressed size, reading (so
    decompressing) only the npy header itself."""
    try:
        with zf.open(info) as member:
            check_npy_header(member, info.file_size, lambda reason: SceneFormatError(path, key, reason))
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise SceneFormatError(path, key, f"corrupt or truncated data ({e})") from None


def read_npz(path: str, max_bytes: int = MAX_SCENE_BYTES) -> Dict[str, np.ndarray]:
    """The arrays of a scene archive, read boundedly: only a regular file (no FIFO, no device); every member
    named like a scene member (:data:`FIXED_MEMBERS`, :data:`SENSOR_SCENE_MEMBERS`, ``lidar_<i>``,
    ``cam_<i>_<camera>_<attr>``), stored or deflated, and all of them together at most ``max_bytes``
    uncompressed by their zip headers, each npy header consistent with its zip header -- all checked before
    any array data is decompressed (zipfile then stops each member at its stated size and checks its CRC)."""
    raw = read_regular_file(path, MAX_SCENE_FILE_BYTES, lambda reason: SceneFormatError(path, "<file>", reason))
    try:
        zf = zipfile.ZipFile(io.BytesIO(raw))
    except (zipfile.BadZipFile, ValueError, EOFError):
        raise SceneFormatError(path, "<file>", "not a scene archive (truncated or corrupt npz/zip)") from None
    out: Dict[str, np.ndarray] = {}
    with zf:
        infos = zf.infolist()
        seen = set()
        total = 0
        for info in infos:
            name = info.filename
            key = name[:-4] if name.endswith(".npy") else name
            if not name.endswith(".npy") or not (
                key in FIXED_MEMBERS
                or key in SENSOR_SCENE_MEMBERS
                or key in LANE_GRAPH_MEMBERS
                or SENSOR_MEMBER_RE.match(key)
            ):
                raise SceneFormatError(path, key, "unknown member (not part of a scene file)")
            if key in seen:
                raise SceneFormatError(path, key, "duplicate member")
            seen.add(key)
            if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                raise SceneFormatError(path, key, f"unsupported zip compression {info.compress_type}")
            if key == "header" and info.file_size > MAX_HEADER_BYTES:
                raise SceneFormatError(path, key, f"{info.file_size} bytes, more than {MAX_HEADER_BYTES}")
            total += info.file_size
            if total > max_bytes:
                raise SceneFormatError(
                    path,
                    key,
                    f"the members hold more than {max_bytes} bytes uncompressed (refused before decompressing)",
                )
        for info in infos:
            _member_header(path, zf, info, info.filename[:-4])
        for info in infos:
            key = info.filename[:-4]
            try:
                with zf.open(info) as member:
                    out[key] = np.lib.format.read_array(member, allow_pickle=False)
            except (zipfile.BadZipFile, EOFError, ValueError, OSError) as e:
                raise SceneFormatError(path, key, f"corrupt or truncated data ({e})") from None
    return out


def unpack_lane_graph(h: Dict[str, Any], a: Dict[str, np.ndarray]) -> LaneGraph:
    def split(kind):
        c, o = a[f"lane_graph_{kind}_coords"], a[f"lane_graph_{kind}_offsets"]
        return [np.asarray(c[o[i] : o[i + 1]], np.float64) for i in range(len(o) - 1)]

    return LaneGraph(
        tokens=list(h["tokens"]),
        layers=list(h["layers"]),
        polygons=split("polygon"),
        baselines=split("baseline"),
        speed_limits=np.asarray(a["lane_graph_speed_limits"], np.float64).copy(),
        intersections=split("intersection"),
    )


def unpack_metric(h: Dict[str, Any], a: Dict[str, np.ndarray]) -> MetricScene:
    offs = a["map_offsets"]
    ext = [a["map_coords"][offs[i] : offs[i + 1]] for i in range(len(offs) - 1)]
    return MetricScene(
        token=h["token"],
        log_name=h["log_name"],
        ego=EgoState(int(h["ego_time_us"]), a["ego_rear_axle"], a["ego_velocity"], a["ego_acceleration"]),
        map=MapPolygons(list(h["map_tokens"]), list(h["map_layers"]), list(h["map_roadblock_ids"]), ext),
        route_lane_ids=list(h["route_lane_ids"]),
        route_roadblock_ids=list(h["route_roadblock_ids"]),
        centerline=a["centerline"],
        objects=TrackedObjects(
            list(h["obj_tokens"]),
            list(h["obj_types"]),
            a["obj_present"],
            a["obj_poses"],
            a["obj_velocities"],
            a["obj_sizes"],
        ),
        red_light_lane_connectors=[list(x) for x in h["red_light_lane_connectors"]],
        reference=a["reference"],
        reference_origin=h["reference_origin"],
        human_trajectory=a["human_trajectory"],
        map_radius=float(h["map_radius"]),
        family=h["family"],
        extra=dict(h["extra"]),
        v2=v2_block_from_json(
            h["navsim_v2"],
            current_time_us=int(h["ego_time_us"]),
            current_state=np.concatenate([a["ego_rear_axle"], a["ego_velocity"], a["ego_acceleration"]]),
        )
        if "navsim_v2" in h
        else None,
    )


def unpack_scene(h: Dict[str, Any], a: Dict[str, np.ndarray]) -> Any:
    md = nd.SceneMetadata(**h["metadata"])
    lidar_frames = set(h["lidar_frames"])
    cams_by_frame: Dict[int, List[str]] = {}
    for i, name in h["cameras"]:
        cams_by_frame.setdefault(i, []).append(name)
    frames = []
    off = a["ann_offsets"]
    for i, tok in enumerate(h["frame_tokens"]):
        ann = nd.Annotations(
            boxes=a["ann_boxes"][off[i] : off[i + 1]],
            names=list(h["ann_names"][i]),
            velocity_3d=a["ann_velocity"][off[i] : off[i + 1]],
            instance_tokens=list(h["ann_instance_tokens"][i]),
            track_tokens=list(h["ann_track_tokens"][i]),
        )
        ego = nd.EgoStatus(
            ego_pose=a["frame_ego_pose"][i],
            ego_velocity=a["frame_ego_velocity"][i],
            ego_acceleration=a["frame_ego_acceleration"][i],
            driving_command=a["frame_driving_command"][i],
            in_global_frame=bool(h["in_global_frame"][i]),
        )
        lidar = nd.Lidar(a[f"lidar_{i}"] if i in lidar_frames else None)
        cams = {}
        for name in nd.CAMERA_NAMES:
            if name in cams_by_frame.get(i, []):
                p = f"cam_{i}_{name}_"
                cams[name] = nd.Camera(
                    image=a[p + "image"],
                    sensor2lidar_rotation=a[p + "sensor2lidar_rotation"],
                    sensor2lidar_translation=a[p + "sensor2lidar_translation"],
                    intrinsics=a[p + "intrinsics"],
                )
            else:
                cams[name] = nd.Camera()
        frames.append(
            nd.Frame(
                token=tok,
                timestamp=int(h["frame_timestamps"][i]),
                roadblock_ids=list(h["frame_roadblock_ids"][i]),
                traffic_lights=[(x[0], bool(x[1])) for x in h["frame_traffic_lights"][i]],
                annotations=ann,
                ego_status=ego,
                lidar=lidar,
                cameras=nd.Cameras(**cams),
            )
        )
    return nd.Scene(scene_metadata=md, map_api=None, frames=frames)
