"""Validation of a scene file's header and arrays (presence, dtype, shape, finiteness, bounds, cross-field
consistency): every failure raises :class:`SceneFormatError` naming the file, the field and the reason. Run on
every load and before every write (scenes/io.py), so a file we write is one we can read back."""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np

from ..common.errors import SceneFormatError
from .limits import MAX_ACCEL, MAX_COORD, MAX_RADIUS, MAX_SIZE, MAX_SPEED, MAX_TIME_US
from .metric_scene import MAP_LAYERS, NUM_OBS_STEPS, OBJECT_TYPES
from .scene_file_layout import CAMERA_ATTRS, FIXED_MEMBERS, LANE_GRAPH_MEMBERS, LANE_GRAPH_VERSION, SENSOR_SCENE_MEMBERS
from .v2_block import v2_block_from_json


def check_members(path: Optional[str], header: Dict[str, Any], arrays: Dict[str, np.ndarray]) -> None:
    """Refuse members the (validated) header does not account for (a ``lidar_<i>`` / camera member it does not
    list, sensor-scene arrays of a scene without one)."""
    expected = set(FIXED_MEMBERS) - {"header"}
    s = header.get("scene")
    if s is not None:
        expected |= SENSOR_SCENE_MEMBERS
        expected |= {f"lidar_{i}" for i in s["lidar_frames"]}
        expected |= {f"cam_{i}_{name}_{attr}" for i, name in s["cameras"] for attr in CAMERA_ATTRS}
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


def validate_header(path: Optional[str], header: Dict[str, Any], arrays: Dict[str, np.ndarray]) -> None:
    """Check that header + arrays form a valid scene; raise SceneFormatError otherwise (the metric block, its
    optional NAVSIM v2 block, the optional lane graph, then the optional sensor scene, in that order)."""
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
    _validate_metric_arrays(path, m, arrays)
    if "navsim_v2" in m:  # raises SceneFormatError naming the file and the navsim_v2.* field
        cur = np.concatenate([arrays["ego_rear_axle"], arrays["ego_velocity"], arrays["ego_acceleration"]])
        v2_block_from_json(m["navsim_v2"], path or "<scene>", current_time_us=m["ego_time_us"], current_state=cur)
    if header.get("lane_graph") is not None or any(k in arrays for k in LANE_GRAPH_MEMBERS):
        _validate_lane_graph(path, header.get("lane_graph"), arrays)
    if header.get("scene") is not None:
        _validate_sensor_scene(path, header["scene"], arrays)


def _validate_metric_arrays(path: Optional[str], m: Dict[str, Any], arrays: Dict[str, np.ndarray]) -> None:
    """The metric block's arrays against its (type-checked) header fields ``m``: ego state, map rings,
    centerline, tracked objects, red lights, reference and human trajectory."""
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


def _validate_sensor_scene(path: Optional[str], s: Dict[str, Any], arrays: Dict[str, np.ndarray]) -> None:
    """The sensor scene's header block ``s`` and its per-frame arrays (ego status, annotations, LiDAR, cameras)."""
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
