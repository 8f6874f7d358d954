"""Versioned on-disk scene format (``*.scene.npz``): a NAVSIM-shaped Scene plus its MetricScene.

One compressed ``.npz`` per scene (no pickle: loaded with ``allow_pickle=False``). Member ``header`` is a
UTF-8 JSON document (uint8 array) with the format name and version, strings and lists; every other member
is a plain numeric array. Loading validates every field (presence, dtype, shape, finiteness, cross-field
consistency) and raises :class:`SceneFormatError` naming the file, the field and the reason.
Writes are atomic (temporary file + ``os.replace``). Layout: docs/scene_format.md.
"""

from __future__ import annotations

import io
import json
import os
import re
import zipfile
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ..common import dataclasses as nd
from ..common.atomic import atomic_open
from ..common.bounded_io import check_npy_header, read_regular_file
from ..common.config_files import parse_json_text
from ..common.errors import SceneFormatError
from .lane_graph import LaneGraph
from .limits import MAX_ACCEL, MAX_COORD, MAX_RADIUS, MAX_SIZE, MAX_SPEED, MAX_TIME_US
from .metric_scene import MAP_LAYERS, NUM_OBS_STEPS, OBJECT_TYPES, EgoState, MapPolygons, MetricScene, TrackedObjects
from .v2_block import v2_block_from_json, v2_block_to_json

FORMAT_NAME = "drivedpo-scene"
FORMAT_VERSION = 1
SCENE_SUFFIX = ".scene.npz"
MANIFEST_NAME = "manifest.json"
#: sub-folder of a suite holding the extra frames of a two-stage suite (``scenes generate --two-stage K``):
#: :func:`list_scene_files` leaves it out unless asked, so caches, anchors and training never see those frames
TWO_STAGE_DIR = "two_stage"
#: the two-stage suite's mapping file (NAVSIM's ``reactive_all_mapping``), next to ``manifest.json``
TWO_STAGE_MAPPING_NAME = "two_stage_mapping.yaml"
#: version of the optional ``lane_graph`` header block (and its ``lane_graph_*`` members)
LANE_GRAPH_VERSION = 1


@dataclass
class SceneRecord:
    """What one scene file holds: the scoring world, and (optionally) the NAVSIM-shaped sensor Scene."""

    metric: MetricScene
    scene: Optional[Any] = None  # common.dataclasses.Scene, None for imported (JSON / metric-cache) scenes
    #: lanes / lane connectors with baselines and speed limits for reactive IDM traffic (scenes/lane_graph.py);
    #: None when the file has none (every file written before the block existed)
    lane_graph: Optional[LaneGraph] = None

    @property
    def token(self) -> str:
        return self.metric.token


# ----------------------------------------------------------------------------------------------- writing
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


def _pack_metric(m: MetricScene, arrays: Dict[str, np.ndarray]) -> Dict[str, Any]:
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


def _pack_scene(s: Any, arrays: Dict[str, np.ndarray]) -> Dict[str, Any]:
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


def _pack_lane_graph(g: LaneGraph, arrays: Dict[str, np.ndarray]) -> Dict[str, Any]:
    """The ``lane_graph`` header block and its members: lane polygons and baselines as ragged (N, 2) float64
    arrays with (L + 1,) int64 offsets, speed limits (L,) float64 [m/s] (NaN = none), intersection rings."""
    arrays["lane_graph_polygon_coords"], arrays["lane_graph_polygon_offsets"] = _ragged(g.polygons, 2, np.float64)
    arrays["lane_graph_baseline_coords"], arrays["lane_graph_baseline_offsets"] = _ragged(g.baselines, 2, np.float64)
    arrays["lane_graph_speed_limits"] = np.asarray(g.speed_limits, np.float64).reshape(len(g.tokens))
    arrays["lane_graph_intersection_coords"], arrays["lane_graph_intersection_offsets"] = _ragged(
        g.intersections, 2, np.float64
    )
    return {"version": LANE_GRAPH_VERSION, "tokens": list(g.tokens), "layers": list(g.layers)}


def save_scene(path: str, record: SceneRecord) -> None:
    """Write ``record`` to ``path`` atomically (validated first, so a bad record never reaches disk). A record
    without a lane graph writes exactly the members and header it did before the block existed."""
    arrays: Dict[str, np.ndarray] = {}
    header: Dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION}
    header["metric"] = _pack_metric(record.metric, arrays)
    header["scene"] = _pack_scene(record.scene, arrays) if record.scene is not None else None
    if record.lane_graph is not None:
        header["lane_graph"] = _pack_lane_graph(record.lane_graph, arrays)
    _validate(path, header, arrays)  # never write what we could not read back
    arrays["header"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    with atomic_open(path, "wb") as fh:
        _savez_fast(fh, arrays)


def _savez_fast(fh, arrays: Dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` with zlib level 1 (a standard npz; about 5x faster to write than level 6 for
    the camera images and LiDAR, at ~1.5x their size)."""
    with zipfile.ZipFile(fh, mode="w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True) as zf:
        for name, value in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)


# ----------------------------------------------------------------------------------------------- reading
#: the most bytes a scene archive may hold uncompressed (all members together; a synthetic scene with sensors
#: holds ~6 MB, a NAVSIM scene with 8 full-size cameras x 4 frames ~250 MB); checked against the zip and npy
#: headers before anything is decompressed
MAX_SCENE_BYTES = 1 << 30
#: the largest scene file read at all
MAX_SCENE_FILE_BYTES = 1 << 30
#: the largest ``header`` member (JSON)
MAX_HEADER_BYTES = 64 << 20

#: the members a scene file may have (besides ``lidar_<i>`` and ``cam_<i>_<camera>_<attr>``, which the header lists)
FIXED_MEMBERS = frozenset(
    {
        "header",
        "ego_rear_axle",
        "ego_velocity",
        "ego_acceleration",
        "map_coords",
        "map_offsets",
        "centerline",
        "obj_present",
        "obj_poses",
        "obj_velocities",
        "obj_sizes",
        "reference",
        "human_trajectory",
    }
)
SENSOR_SCENE_MEMBERS = frozenset(
    {
        "frame_ego_pose",
        "frame_ego_velocity",
        "frame_ego_acceleration",
        "frame_driving_command",
        "ann_boxes",
        "ann_offsets",
        "ann_velocity",
    }
)
#: the members of the optional lane graph (present exactly when the header has a ``lane_graph`` block)
LANE_GRAPH_MEMBERS = frozenset(
    {
        "lane_graph_polygon_coords",
        "lane_graph_polygon_offsets",
        "lane_graph_baseline_coords",
        "lane_graph_baseline_offsets",
        "lane_graph_speed_limits",
        "lane_graph_intersection_coords",
        "lane_graph_intersection_offsets",
    }
)
_CAMERA_ATTRS = ("image", "sensor2lidar_rotation", "sensor2lidar_translation", "intrinsics")
_MEMBER_RE = re.compile(
    r"^(?:lidar_\d{1,4}|cam_\d{1,4}_(?:" + "|".join(nd.CAMERA_NAMES) + r")_(?:" + "|".join(_CAMERA_ATTRS) + r"))$"
)


def _member_header(path: str, zf: zipfile.ZipFile, info: zipfile.ZipInfo, key: str) -> None:
    """Check a member's npy header (dtype, shape) against its zip header's uncompressed size, reading (so
    decompressing) only the npy header itself."""
    try:
        with zf.open(info) as member:
            check_npy_header(member, info.file_size, lambda reason: SceneFormatError(path, key, reason))
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise SceneFormatError(path, key, f"corrupt or truncated data ({e})") from None


def _read_npz(path: str, max_bytes: int = MAX_SCENE_BYTES) -> Dict[str, np.ndarray]:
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
                or _MEMBER_RE.match(key)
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


def _check_members(path: Optional[str], header: Dict[str, Any], arrays: Dict[str, np.ndarray]) -> None:
    """Refuse members the (validated) header does not account for (a ``lidar_<i>`` / camera member it does not
    list, sensor-scene arrays of a scene without one)."""
    expected = set(FIXED_MEMBERS) - {"header"}
    s = header.get("scene")
    if s is not None:
        expected |= SENSOR_SCENE_MEMBERS
        expected |= {f"lidar_{i}" for i in s["lidar_frames"]}
        expected |= {f"cam_{i}_{name}_{attr}" for i, name in s["cameras"] for attr in _CAMERA_ATTRS}
    if header.get("lane_graph") is not None:
        expected |= LANE_GRAPH_MEMBERS
    for key in sorted(set(arrays) - expected):
        raise SceneFormatError(path, key, "unknown member (the header does not list it)")


def _bounded(path, name: str, a: np.ndarray, limit: float, cols=None) -> None:
    """Refuse |values| (of the last-axis columns ``cols``) above ``limit`` (scenes/limits.py)."""
    v = a if cols is None else a[..., cols]
    if v.size and float(np.max(np.abs(v))) > limit:
        bad = np.argwhere(np.abs(v) > limit)[0]
        raise SceneFormatError(path, name, f"value beyond +-{limit:g} at index {tuple(int(i) for i in bad)}")


def _need(path, arrays, name, kind, shape, finite=True) -> np.ndarray:
    if name not in arrays:
        raise SceneFormatError(path, name, "missing")
    a = arrays[name]
    if a.dtype.kind not in kind:
        raise SceneFormatError(path, name, f"dtype {a.dtype} is not of kind '{kind}'")
    if len(a.shape) != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise SceneFormatError(path, name, f"shape {tuple(a.shape)} does not match {want}")
    if finite and a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise SceneFormatError(path, name, f"non-finite value (NaN/inf) at index {tuple(int(i) for i in bad)}")
    return a


def _hfield(path, d, name, typ, prefix):
    if not isinstance(d, dict) or name not in d:
        raise SceneFormatError(path, f"{prefix}{name}", "missing")
    v = d[name]
    if typ is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if not isinstance(v, typ):
        raise SceneFormatError(path, f"{prefix}{name}", f"expected {typ.__name__}, got {type(v).__name__}")
    return v


def _validate(path: Optional[str], header: Dict[str, Any], arrays: Dict[str, np.ndarray]) -> None:
    """Check that header + arrays form a valid scene; raise SceneFormatError otherwise."""
    m = header.get("metric")
    if not isinstance(m, dict):
        raise SceneFormatError(path, "header.metric", "missing")
    for k, t in (
        ("token", str),
        ("log_name", str),
        ("ego_time_us", int),
        ("map_tokens", list),
        ("map_layers", list),
        ("map_roadblock_ids", list),
        ("map_radius", float),
        ("route_lane_ids", list),
        ("route_roadblock_ids", list),
        ("obj_tokens", list),
        ("obj_types", list),
        ("red_light_lane_connectors", list),
        ("reference_origin", str),
        ("family", str),
        ("extra", dict),
    ):
        _hfield(path, m, k, t, "metric.")
    _bounded(path, "ego_rear_axle", _need(path, arrays, "ego_rear_axle", "f", (3,)), MAX_COORD)
    _bounded(path, "ego_velocity", _need(path, arrays, "ego_velocity", "f", (2,)), MAX_SPEED)
    _bounded(path, "ego_acceleration", _need(path, arrays, "ego_acceleration", "f", (2,)), MAX_ACCEL)
    if not 0 <= m["ego_time_us"] <= MAX_TIME_US:
        raise SceneFormatError(path, "metric.ego_time_us", f"{m['ego_time_us']} outside [0, {MAX_TIME_US}]")
    if not 0 < m["map_radius"] <= MAX_RADIUS:  # (NaN fails too)
        raise SceneFormatError(path, "metric.map_radius", f"{m['map_radius']} outside (0, {MAX_RADIUS:g}]")
    P = len(m["map_tokens"])
    if len(m["map_layers"]) != P or len(m["map_roadblock_ids"]) != P:
        raise SceneFormatError(path, "metric.map_layers", f"{len(m['map_layers'])} layers for {P} map tokens")
    for i, layer in enumerate(m["map_layers"]):
        if layer not in MAP_LAYERS:
            raise SceneFormatError(
                path, f"metric.map_layers[{i}]", f"unknown layer '{layer}' (expected one of {MAP_LAYERS})"
            )
    coords = _need(path, arrays, "map_coords", "f", (None, 2))
    _bounded(path, "map_coords", coords, MAX_COORD)
    offs = _need(path, arrays, "map_offsets", "i", (P + 1,))
    if offs[0] != 0 or offs[-1] != len(coords) or np.any(np.diff(offs) < 3):
        raise SceneFormatError(path, "map_offsets", "inconsistent ring offsets (each polygon needs >= 3 points)")
    cl = _need(path, arrays, "centerline", "f", (None, 3))
    _bounded(path, "centerline", cl, MAX_COORD, [0, 1])
    if len(cl) < 2:
        raise SceneFormatError(path, "centerline", f"needs >= 2 poses, has {len(cl)}")
    O = len(m["obj_tokens"])
    if len(m["obj_types"]) != O:
        raise SceneFormatError(path, "metric.obj_types", f"{len(m['obj_types'])} types for {O} tokens")
    for i, t in enumerate(m["obj_types"]):
        if t not in OBJECT_TYPES:
            raise SceneFormatError(path, f"metric.obj_types[{i}]", f"unknown object type '{t}'")
    _need(path, arrays, "obj_present", "b", (O, NUM_OBS_STEPS))
    _bounded(path, "obj_poses", _need(path, arrays, "obj_poses", "f", (O, NUM_OBS_STEPS, 3)), MAX_COORD, [0, 1])
    _bounded(path, "obj_velocities", _need(path, arrays, "obj_velocities", "f", (O, NUM_OBS_STEPS, 2)), MAX_SPEED)
    sizes = _need(path, arrays, "obj_sizes", "f", (O, 3))
    _bounded(path, "obj_sizes", sizes, MAX_SIZE)
    if np.any(sizes[:, :2] <= 0):
        raise SceneFormatError(path, "obj_sizes", "object length and width must be > 0")
    if len(m["red_light_lane_connectors"]) != NUM_OBS_STEPS:
        raise SceneFormatError(
            path,
            "metric.red_light_lane_connectors",
            f"needs {NUM_OBS_STEPS} steps, has {len(m['red_light_lane_connectors'])}",
        )
    ref = _need(path, arrays, "reference", "f", (None, 8))
    _bounded(path, "reference", ref, MAX_COORD, [0, 1])
    if len(ref) < 41:
        raise SceneFormatError(path, "reference", f"needs >= 41 states (4 s at 10 Hz), has {len(ref)}")
    _need(path, arrays, "human_trajectory", "f", (8, 3))
    if "navsim_v2" in m:  # raises SceneFormatError naming the file and the navsim_v2.* field
        cur = np.concatenate([arrays["ego_rear_axle"], arrays["ego_velocity"], arrays["ego_acceleration"]])
        v2_block_from_json(m["navsim_v2"], path or "<scene>", current_time_us=m["ego_time_us"], current_state=cur)
    if header.get("lane_graph") is not None or any(k in arrays for k in LANE_GRAPH_MEMBERS):
        _validate_lane_graph(path, header.get("lane_graph"), arrays)
    s = header.get("scene")
    if s is None:
        return
    md = _hfield(path, s, "metadata", dict, "scene.")
    nh = _hfield(path, md, "num_history_frames", int, "scene.metadata.")
    nf = _hfield(path, md, "num_future_frames", int, "scene.metadata.")
    F = nh + nf
    for k in (
        "frame_tokens",
        "frame_timestamps",
        "frame_roadblock_ids",
        "frame_traffic_lights",
        "ann_names",
        "ann_instance_tokens",
        "ann_track_tokens",
        "in_global_frame",
    ):
        v = _hfield(path, s, k, list, "scene.")
        if len(v) != F:
            raise SceneFormatError(path, f"scene.{k}", f"{len(v)} entries for {F} frames")
    _need(path, arrays, "frame_ego_pose", "f", (F, 3))
    _need(path, arrays, "frame_ego_velocity", "f", (F, 2))
    _need(path, arrays, "frame_ego_acceleration", "f", (F, 2))
    _need(path, arrays, "frame_driving_command", "i", (F, 4))
    boxes = _need(path, arrays, "ann_boxes", "f", (None, 7))
    aoff = _need(path, arrays, "ann_offsets", "i", (F + 1,))
    _need(path, arrays, "ann_velocity", "f", (len(boxes), 3))
    if aoff[0] != 0 or aoff[-1] != len(boxes) or np.any(np.diff(aoff) < 0):
        raise SceneFormatError(path, "ann_offsets", "inconsistent annotation offsets")
    for i in range(F):
        n = int(aoff[i + 1] - aoff[i])
        for k in ("ann_names", "ann_instance_tokens", "ann_track_tokens"):
            if len(s[k][i]) != n:
                raise SceneFormatError(path, f"scene.{k}[{i}]", f"{len(s[k][i])} entries for {n} boxes")
    for i in _hfield(path, s, "lidar_frames", list, "scene."):
        _need(path, arrays, f"lidar_{i}", "f", (6, None))
    for c, entry in enumerate(_hfield(path, s, "cameras", list, "scene.")):
        if not isinstance(entry, list) or len(entry) != 2:
            raise SceneFormatError(path, f"scene.cameras[{c}]", f"expected [frame index, camera name], got {entry!r}")
        i, name = entry
        _need(path, arrays, f"cam_{i}_{name}_image", "u", (None, None, 3))
        _need(path, arrays, f"cam_{i}_{name}_sensor2lidar_rotation", "f", (3, 3))
        _need(path, arrays, f"cam_{i}_{name}_sensor2lidar_translation", "f", (3,))
        _need(path, arrays, f"cam_{i}_{name}_intrinsics", "f", (3, 3))


def _ragged_offsets(path, arrays, name: str, n: int, n_coords: int, min_len: int) -> np.ndarray:
    offs = _need(path, arrays, name, "i", (n + 1,))
    if offs[0] != 0 or offs[-1] != n_coords or np.any(np.diff(offs) < min_len):
        raise SceneFormatError(path, name, f"inconsistent offsets (each entry needs >= {min_len} points)")
    return offs


def _validate_lane_graph(path: Optional[str], g: Any, arrays: Dict[str, np.ndarray]) -> None:
    """The optional lane graph: header block ``lane_graph`` {version, tokens, layers} and the
    :data:`LANE_GRAPH_MEMBERS` arrays, all or nothing."""
    if g is None:
        key = sorted(k for k in arrays if k in LANE_GRAPH_MEMBERS)[0]
        raise SceneFormatError(path, key, "lane-graph member without a 'lane_graph' header block")
    if not isinstance(g, dict):
        raise SceneFormatError(path, "lane_graph", f"expected an object, got {type(g).__name__}")
    version = g.get("version")
    if version != LANE_GRAPH_VERSION or isinstance(version, bool):
        raise SceneFormatError(
            path, "lane_graph.version", f"unknown version {version!r} (this build reads {LANE_GRAPH_VERSION})"
        )
    tokens = _hfield(path, g, "tokens", list, "lane_graph.")
    layers = _hfield(path, g, "layers", list, "lane_graph.")
    L = len(tokens)
    if len(layers) != L:
        raise SceneFormatError(path, "lane_graph.layers", f"{len(layers)} layers for {L} lanes")
    for i, t in enumerate(tokens):
        if not isinstance(t, str) or not t:
            raise SceneFormatError(path, f"lane_graph.tokens[{i}]", "expected a non-empty string")
    if len(set(tokens)) != L:
        raise SceneFormatError(path, "lane_graph.tokens", "duplicate lane tokens")
    for i, layer in enumerate(layers):
        if layer not in ("LANE", "LANE_CONNECTOR"):
            raise SceneFormatError(path, f"lane_graph.layers[{i}]", f"expected LANE or LANE_CONNECTOR, got {layer!r}")
    for kind, min_len, n in (("polygon", 3, L), ("baseline", 3, L), ("intersection", 3, None)):
        coords = _need(path, arrays, f"lane_graph_{kind}_coords", "f", (None, 2))
        _bounded(path, f"lane_graph_{kind}_coords", coords, MAX_COORD)
        if n is None:
            if f"lane_graph_{kind}_offsets" not in arrays:
                raise SceneFormatError(path, f"lane_graph_{kind}_offsets", "missing")
            offs = arrays[f"lane_graph_{kind}_offsets"]
            n = offs.shape[0] - 1 if offs.ndim == 1 else 0  # a wrong shape is reported by _ragged_offsets
            if n < 0:
                raise SceneFormatError(path, f"lane_graph_{kind}_offsets", "needs at least one entry (0)")
        _ragged_offsets(path, arrays, f"lane_graph_{kind}_offsets", n, len(coords), min_len)
    sl = _need(path, arrays, "lane_graph_speed_limits", "f", (L,), finite=False)
    bad = ~np.isnan(sl) & ~((sl >= 0) & (sl <= MAX_SPEED))
    if bad.any():
        i = int(np.argmax(bad))
        raise SceneFormatError(
            path, "lane_graph_speed_limits", f"value {sl[i]!r} at index {i} is not NaN (none) or in [0, {MAX_SPEED:g}]"
        )


def _unpack_lane_graph(h: Dict[str, Any], a: Dict[str, np.ndarray]) -> LaneGraph:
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


def _unpack_metric(h: Dict[str, Any], a: Dict[str, np.ndarray]) -> MetricScene:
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


def _unpack_scene(h: Dict[str, Any], a: Dict[str, np.ndarray]) -> Any:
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


def load_scene(path: str, with_sensors: bool = True) -> SceneRecord:
    """Read and validate a ``*.scene.npz`` file. ``with_sensors=False`` skips building the sensor Scene."""
    arrays = _read_npz(path)
    if "header" not in arrays:
        raise SceneFormatError(path, "header", "missing (not a drivedpo scene file)")
    try:
        text = arrays.pop("header").tobytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneFormatError(path, "header", f"not valid JSON ({e})") from None
    # the one bounded JSON parser (common.config_files): nesting checked before parsing, duplicate keys refused
    header = parse_json_text(
        text, lambda key, reason: SceneFormatError(path, "header" if key == "<document>" else f"header.{key}", reason)
    )
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise SceneFormatError(
            path,
            "header.format",
            f"expected '{FORMAT_NAME}', got {header.get('format') if isinstance(header, dict) else header!r}",
        )
    if header.get("version") != FORMAT_VERSION:
        raise SceneFormatError(
            path,
            "header.version",
            f"unknown format version {header.get('version')!r} (this build reads version {FORMAT_VERSION})",
        )
    _validate(path, header, arrays)
    _check_members(path, header, arrays)
    try:
        metric = _unpack_metric(header["metric"], arrays)
        scene = _unpack_scene(header["scene"], arrays) if (with_sensors and header.get("scene") is not None) else None
        lg = header.get("lane_graph")
        graph = _unpack_lane_graph(lg, arrays) if lg is not None else None
    except SceneFormatError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as e:  # a header that passed _validate
        # but does not hold what it names (e.g. a pose of two values: "not enough values to unpack"): name the file
        raise SceneFormatError(path, "header", f"malformed ({type(e).__name__}: {e})") from None
    return SceneRecord(metric, scene, graph)


def list_scene_files(directory: str, include_two_stage: bool = False) -> List[str]:
    """Sorted scene files (``*.scene.npz``) under ``directory`` (recursively). The extra frames of a two-stage
    suite (``directory/two_stage/``, :data:`TWO_STAGE_DIR`) only with ``include_two_stage``."""
    out = []
    skip = os.path.normpath(os.path.join(directory, TWO_STAGE_DIR))
    for root, dirs, files in os.walk(directory):
        if not include_two_stage and os.path.normpath(root) == os.path.normpath(directory):
            dirs[:] = [d for d in dirs if os.path.normpath(os.path.join(root, d)) != skip]
        out.extend(os.path.join(root, f) for f in files if f.endswith(SCENE_SUFFIX))
    return sorted(out)


def prepare_scene_dir(directory: str, planned: Sequence[str], force: bool = False) -> int:
    """Make ``directory`` ready for a suite of the scene files ``planned`` (paths relative to it). Allowed without
    ``force``: a missing or empty directory, or one whose scene files are all planned ones (an interrupted or
    repeated run of the same command, or a smaller suite of the same seed: resumed, the manifest rewritten).
    Scene files of another suite (another seed, families or a larger ``n``), which a later ``cache build
    --scenes`` would take in, are refused (:class:`OutputRefusedError`) unless ``force``, which removes our own
    files only (every ``*.scene.npz``, our temporary ``.npz`` files, ``manifest.json``, ``two_stage_mapping.yaml``)
    and nothing else.
    Returns the number of files removed."""
    from ..common.atomic import TMP_PREFIX
    from ..common.errors import OutputRefusedError

    if not os.path.isdir(directory):
        if os.path.lexists(directory):
            raise OutputRefusedError(directory, "--out exists and is not a directory")
        return 0
    keep = {os.path.normpath(p) for p in planned}
    stale = [
        p
        for p in list_scene_files(directory, include_two_stage=True)
        if os.path.normpath(os.path.relpath(p, directory)) not in keep
    ]
    if not stale:
        return 0
    if not force:
        raise OutputRefusedError(
            directory,
            f"holds {len(stale)} scene files of another suite (e.g. {os.path.relpath(stale[0], directory)}); "
            "pass --force to remove its scene files and regenerate",
        )
    removed = 0
    for root, _, files in os.walk(directory):
        for f in files:
            if (
                f.endswith(SCENE_SUFFIX)
                or (f.startswith(TMP_PREFIX) and f.endswith(".npz"))
                or (f in (MANIFEST_NAME, TWO_STAGE_MAPPING_NAME) and root == directory)
            ):
                os.unlink(os.path.join(root, f))
                removed += 1
    return removed
