"""Import / export the plain-JSON scene interchange format ``pdm-scene/1`` (docs/scene_json.md).

Import reproduces how NAVSIM v1.1 would see the scene: ego velocity/acceleration stored as float32 (kept as given
with ``navsim_v2.ego_status_dtype: "float64"``, scenes/v2_block.py), tracked
objects taken at t = 0, 0.5, ..., 5.0 s only and interpolated to 10 Hz like metric caching does, the
drivable-area map restricted to the square of half-side ``map.radius`` around the ego centre in
PDMDrivableMap order, the route lane ids and the reference trajectory as given.
Imported scenes have no human trajectory; ``human_trajectory`` is filled from the reference (ego frame,
0.5 .. 4.0 s) and ``extra["human_from"] = "reference"`` says so.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Dict, List

import numpy as np

from ..common.bounded_io import read_regular_file
from ..common.config_files import parse_json_text
from ..common.errors import SceneFormatError
from ..common.vehicle import (
    PACIFICA_FRONT_LENGTH,
    PACIFICA_REAR_LENGTH,
    PACIFICA_WHEEL_BASE,
    PACIFICA_WIDTH,
    REAR_AXLE_TO_CENTER,
)
from .json_fields import check_value, float_array, get_field, opt_str, str_list
from .limits import MAX_ACCEL, MAX_COORD, MAX_HEADING, MAX_RADIUS, MAX_SIZE, MAX_SPEED, MAX_TIME_US
from .map_builder import KNOWN_RAW_LAYERS, RawMapObject, build_drivable_map
from .metric_scene import NUM_OBS_STEPS, OBJECT_TYPES, REFERENCE_COLUMNS, EgoState, MetricScene
from .observation import GlobalBox, interpolate_observation

FORMAT = "pdm-scene/1"


#: the largest JSON scene file read (a real NAVSIM scene with a 100 m map is a few MB)
MAX_JSON_BYTES = 512 << 20
#: the deepest nesting of arrays / objects (the format itself needs 6: map.polygons[i].exterior[j])
MAX_JSON_DEPTH = 32
#: bounds of the values: scenes/limits.py (shared with the scene file reader)
MAX_STEPS_PER_HALF_SECOND = 1000  # tracked_objects.interval_s >= 0.5 ms


def _polygon(path, p, where) -> np.ndarray:
    """A map polygon's exterior: >= 3 finite points within :data:`MAX_COORD`."""
    return float_array(
        path, get_field(path, p, "exterior", list, where), f"{where}exterior", 2, 3, (MAX_COORD, MAX_COORD)
    )


def _check_degenerate(path, raw: List[RawMapObject], fields: List[str], center, radius: float) -> None:
    """Refuse a zero-area map polygon within the map square, as the scorer would refuse the scene (under the
    candidates' name, at score time); one outside the square is dropped by the map builder, as NAVSIM drops it.
    Self-intersecting polygons are kept: NAVSIM scores them, and so does the scorer."""
    import shapely

    flat = [(o, f) for o, f in zip(raw, fields) if not (shapely.Polygon(o.exterior).area > 0.0)]
    if not flat:
        return
    cx, cy = float(center[0]), float(center[1])
    box = shapely.box(cx - radius, cy - radius, cx + radius, cy + radius)
    for o, f in flat:
        if shapely.intersects(shapely.Polygon(o.exterior), box):
            raise SceneFormatError(path, f, "degenerate polygon (zero area) within the map radius")


def _tracked_object(path, o, where):
    typ = get_field(path, o, "type", str, where)
    if typ not in OBJECT_TYPES:
        raise SceneFormatError(path, f"{where}type", f"unknown object type '{typ}'")
    token = get_field(path, o, "token", str, where)
    x = get_field(path, o, "x", float, where, -MAX_COORD, MAX_COORD)
    y = get_field(path, o, "y", float, where, -MAX_COORD, MAX_COORD)
    heading = get_field(path, o, "heading", float, where, -MAX_HEADING, MAX_HEADING)
    length = get_field(path, o, "length", float, where, None, MAX_SIZE)
    width = get_field(path, o, "width", float, where, None, MAX_SIZE)
    height = get_field(path, o, "height", float, where, -MAX_SIZE, MAX_SIZE)
    if length <= 0 or width <= 0:
        raise SceneFormatError(path, f"{where}length", "object length and width must be > 0")
    vx = get_field(path, o, "vx", float, where, -MAX_SPEED, MAX_SPEED, optional=True, default=0.0)
    vy = get_field(path, o, "vy", float, where, -MAX_SPEED, MAX_SPEED, optional=True, default=0.0)
    h = math.atan2(math.sin(heading), math.cos(heading))  # normalize_angle, as NAVSIM
    return GlobalBox(token, typ, x, y, h, length, width, height, vx, vy)


def scene_from_json_dict(d: Dict[str, Any], path: str = "<json>") -> MetricScene:
    """A MetricScene of a parsed pdm-scene/1 document; every type and range is checked before anything is
    computed (:class:`SceneFormatError` naming the file, the field path and the reason). The sections are read
    in document order (ego, vehicle, map, route, centerline, tracked objects, traffic lights, reference), so the
    first bad field reported is the same whatever the section parsers' layout."""
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise SceneFormatError(
            path, "format", f"expected '{FORMAT}', got {d.get('format') if isinstance(d, dict) else type(d).__name__!r}"
        )
    name = get_field(path, d, "name", str, "")
    token = opt_str(path, d, "token", name)
    log_name = opt_str(path, d, "log_name", name)
    family = opt_str(path, d, "family", "")
    description = opt_str(path, d, "description", "")
    ref_origin = get_field(path, d, "reference_origin", str, "", optional=True, default=None)
    time_us, rear, v, a = _parse_ego(path, d)
    _check_vehicle(path, d)
    radius, raw, raw_fields = _parse_map(path, d)
    route = get_field(path, d, "route", dict, "")
    lane_ids = str_list(path, get_field(path, route, "lane_ids", list, "route."), "route.lane_ids")
    rb_ids = str_list(
        path, get_field(path, route, "roadblock_ids", list, "route.", optional=True, default=[]), "route.roadblock_ids"
    )
    centerline = float_array(
        path, get_field(path, d, "centerline", list, ""), "centerline", 3, 2, (MAX_COORD, MAX_COORD, MAX_HEADING)
    )
    sel = _parse_tracked_objects(path, d)
    red_steps = _parse_red_lights(path, d)
    cols, states = _parse_reference(path, d)
    center = rear[:2] + REAR_AXLE_TO_CENTER * np.array([math.cos(rear[2]), math.sin(rear[2])])
    _check_degenerate(path, raw, raw_fields, center, radius)
    # -- everything is checked: compute
    dmap = build_drivable_map(raw, center, radius)
    objects = interpolate_observation(sel, np.arange(11) * 0.5)
    ref = np.zeros((len(states), 8))
    for j, c in enumerate(REFERENCE_COLUMNS):
        if c in cols:
            ref[:, j] = states[:, cols.index(c)]
    human = _reference_as_human(ref, rear)
    v2 = None
    if "navsim_v2" in d:  # optional NAVSIM v2 block (scenes/v2_block.py); absent in v1.1 files
        from .v2_block import v2_block_from_json

        v2 = v2_block_from_json(d["navsim_v2"], path, int(time_us), np.concatenate([rear, v, a]))
    return MetricScene(
        token=token,
        log_name=log_name,
        ego=EgoState(int(time_us), rear, v, a),
        map=dmap,
        route_lane_ids=lane_ids,
        route_roadblock_ids=rb_ids,
        centerline=centerline,
        objects=objects,
        red_light_lane_connectors=red_steps,
        reference=ref,
        reference_origin="navsim" if ref_origin is None else ref_origin,
        human_trajectory=human,
        map_radius=radius,
        family=family,
        extra={"human_from": "reference", "description": description, "source": "pdm-scene/1"},
        v2=v2,
    )


def _parse_ego(path, d) -> tuple:
    """``(time_us, rear_axle (3,) [m, m, rad], velocity (2,) [m/s], acceleration (2,) [m/s^2])`` of the ``ego``
    block, in the global frame."""
    ego = get_field(path, d, "ego", dict, "")
    time_us = get_field(path, ego, "time_us", int, "ego.", 0, MAX_TIME_US)
    ra = get_field(path, ego, "rear_axle", dict, "ego.")
    rear = np.array(
        [
            get_field(path, ra, "x", float, "ego.rear_axle.", -MAX_COORD, MAX_COORD),
            get_field(path, ra, "y", float, "ego.rear_axle.", -MAX_COORD, MAX_COORD),
            get_field(path, ra, "heading", float, "ego.rear_axle.", -MAX_HEADING, MAX_HEADING),
        ]
    )
    vel = get_field(path, ego, "velocity", dict, "ego.")
    acc = get_field(path, ego, "acceleration", dict, "ego.")
    # float32 values as NAVSIM's EgoStatus of a log frame; kept as given with navsim_v2.ego_status_dtype "float64"
    from .v2_block import ego_status_dtype_of

    ego_dt = np.float32 if ego_status_dtype_of(d.get("navsim_v2"), path) == "float32" else np.float64
    v = np.array(
        [get_field(path, vel, k, float, "ego.velocity.", -MAX_SPEED, MAX_SPEED) for k in ("x", "y")], dtype=ego_dt
    ).astype(np.float64)
    a = np.array(
        [get_field(path, acc, k, float, "ego.acceleration.", -MAX_ACCEL, MAX_ACCEL) for k in ("x", "y")], dtype=ego_dt
    ).astype(np.float64)
    for k in ("tire_steering_angle", "angular_velocity", "angular_acceleration", "tire_steering_rate"):
        get_field(path, ego, k, float, "ego.", optional=True)
    return time_us, rear, v, a


def _check_vehicle(path, d) -> None:
    """The optional ``vehicle`` block: its dimensions are checked and, where they differ from the Pacifica's,
    warned about (scoring always uses the Pacifica, like NAVSIM v1.1)."""
    veh = get_field(path, d, "vehicle", dict, "", optional=True)
    if veh is None:
        return
    expect = {
        "width": PACIFICA_WIDTH,
        "front_length": PACIFICA_FRONT_LENGTH,
        "rear_length": PACIFICA_REAR_LENGTH,
        "wheel_base": PACIFICA_WHEEL_BASE,
    }
    for k, val in expect.items():
        got = get_field(path, veh, k, float, "vehicle.", optional=True)
        if got is not None and abs(got - val) > 1e-9:
            warnings.warn(
                f"{path}: vehicle.{k} = {veh[k]} differs from the Pacifica value {val}; "
                "NAVSIM v1.1 always scores with the Pacifica, and so does this scorer"
            )


def _parse_map(path, d) -> tuple:
    """``(radius [m], raw map objects of the known layers, their field paths)`` of the ``map`` block."""
    mp = get_field(path, d, "map", dict, "")
    radius = get_field(path, mp, "radius", float, "map.", 0.0, MAX_RADIUS)
    if radius <= 0:
        raise SceneFormatError(path, "map.radius", f"must be > 0, got {radius}")
    raw: List[RawMapObject] = []
    raw_fields: List[str] = []
    for i, p in enumerate(get_field(path, mp, "polygons", list, "map.")):
        where = f"map.polygons[{i}]."
        layer = get_field(path, p, "layer", str, where)
        if layer not in KNOWN_RAW_LAYERS:
            continue  # other SemanticMapLayer names are accepted and ignored, like NAVSIM
        ptoken = get_field(path, p, "token", str, where)
        rb = get_field(path, p, "roadblock_id", str, where, optional=True, default="")
        raw.append(RawMapObject(ptoken, layer, _polygon(path, p, where), rb))
        raw_fields.append(f"{where}exterior")
    return radius, raw, raw_fields


def _parse_tracked_objects(path, d) -> list:
    """The tracked objects of the 11 observation steps (0, 0.5, ..., 5.0 s) of the ``tracked_objects`` block;
    every frame is checked, whatever its interval."""
    tob = get_field(path, d, "tracked_objects", dict, "")
    interval = get_field(path, tob, "interval_s", float, "tracked_objects.")
    if not (0.5 / MAX_STEPS_PER_HALF_SECOND <= interval <= 0.5):
        raise SceneFormatError(
            path, "tracked_objects.interval_s", f"{interval} s: must be in [{0.5 / MAX_STEPS_PER_HALF_SECOND}, 0.5] s"
        )
    step = 0.5 / interval
    if abs(step - round(step)) > 1e-9:
        raise SceneFormatError(path, "tracked_objects.interval_s", f"{interval} s does not divide 0.5 s")
    step = int(round(step))
    frames = get_field(path, tob, "frames", list, "tracked_objects.")
    need = 10 * step + 1
    if len(frames) < need:
        raise SceneFormatError(
            path, "tracked_objects.frames", f"{len(frames)} frames at {interval} s; the 5 s observation needs {need}"
        )
    parsed = []
    for f, frame in enumerate(frames):  # every frame is checked; only those at 0, 0.5, ..., 5.0 s are used
        check_value(path, frame, f"tracked_objects.frames[{f}]", list)
        parsed.append([_tracked_object(path, o, f"tracked_objects.frames[{f}][{k}].") for k, o in enumerate(frame)])
    return [parsed[j * step] for j in range(11)]


def _parse_red_lights(path, d) -> List[List[str]]:
    """The red lane connectors of each of the :data:`NUM_OBS_STEPS` 10 Hz steps (optional ``traffic_lights``)."""
    tl = get_field(path, d, "traffic_lights", dict, "", optional=True, default={})
    tl_int = get_field(path, tl, "interval_s", float, "traffic_lights.", optional=True, default=0.1)
    # one list per 10 Hz step (0.1 s) or per 2 Hz step (0.5 s, NAVSIM's native rate: held for the 5 steps of its
    # half second, as the v2 scorer reads lights at 5 * floor(t / 5)); any other rate is refused, never misread
    hold = next((h for h, rate in ((1, 0.1), (5, 0.5)) if abs(tl_int - rate) < 1e-9), None)
    if hold is None:
        raise SceneFormatError(
            path,
            "traffic_lights.interval_s",
            f"{tl_int} s: must be 0.1 (one list per 10 Hz step) or 0.5 (one per 2 Hz step, held for its half second)",
        )
    red = get_field(path, tl, "red_lane_connector_ids", list, "traffic_lights.", optional=True, default=None) or []
    red = [str_list(path, x, f"traffic_lights.red_lane_connector_ids[{k}]") for k, x in enumerate(red)]
    return [list(red[k // hold]) if k // hold < len(red) else [] for k in range(NUM_OBS_STEPS)]


def _parse_reference(path, d) -> tuple:
    """``(column names, states (T, len(columns)))`` of the ``reference_trajectory`` block (10 Hz, T >= 41)."""
    rt = get_field(path, d, "reference_trajectory", dict, "")
    r_int = get_field(path, rt, "interval_s", float, "reference_trajectory.")
    if abs(r_int - 0.1) > 1e-12:
        raise SceneFormatError(
            path, "reference_trajectory.interval_s", f"expected 0.1 s (PDM-Closed at 10 Hz), got {r_int}"
        )
    cols = str_list(path, get_field(path, rt, "columns", list, "reference_trajectory."), "reference_trajectory.columns")
    if len(set(cols)) != len(cols):
        raise SceneFormatError(path, "reference_trajectory.columns", f"duplicate column names in {cols}")
    for c in ("x", "y", "heading"):
        if c not in cols:
            raise SceneFormatError(path, "reference_trajectory.columns", f"missing column '{c}'")
    col_bounds = {"x": MAX_COORD, "y": MAX_COORD, "heading": MAX_HEADING, "vx": MAX_SPEED, "vy": MAX_SPEED}
    states = float_array(
        path,
        get_field(path, rt, "states", list, "reference_trajectory."),
        "reference_trajectory.states",
        len(cols),
        41,
        [col_bounds.get(c, MAX_ACCEL) for c in cols],
    )
    return cols, states


def _reference_as_human(ref: np.ndarray, rear: np.ndarray) -> np.ndarray:
    idx = np.arange(5, 41, 5)
    c, s = math.cos(rear[2]), math.sin(rear[2])
    dx, dy = ref[idx, 0] - rear[0], ref[idx, 1] - rear[1]
    h = ref[idx, 2] - rear[2]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, np.arctan2(np.sin(h), np.cos(h))], -1)


def load_scene_json(path: str) -> MetricScene:
    """Read and validate a pdm-scene/1 file (a regular file of at most :data:`MAX_JSON_BYTES`, nesting at most
    :data:`MAX_JSON_DEPTH` deep)."""
    return scene_from_json_dict(_read_json(path), path)


def load_scene_json_with_lane_graph(path: str) -> tuple:
    """``(MetricScene, LaneGraph or None)`` of a pdm-scene/1 file: the scene as :func:`load_scene_json`, and its
    optional top-level ``lane_graph`` block (scenes/lane_graph.py); a bad block raises :class:`SceneFormatError`
    naming the file and the ``lane_graph.*`` field."""
    from .lane_graph import lane_graph_from_json_dict

    d = _read_json(path)
    metric = scene_from_json_dict(d, path)
    try:
        graph = lane_graph_from_json_dict(d)
    except ValueError as e:
        field, _, reason = str(e).partition(": ")
        raise SceneFormatError(path, field if reason else "lane_graph", reason or field) from None
    return metric, graph


def _read_json(path: str) -> Any:
    raw = read_regular_file(path, MAX_JSON_BYTES, lambda reason: SceneFormatError(path, "<file>", reason))
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneFormatError(path, "<file>", f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    # the one bounded JSON parser (common.config_files): nesting checked before parsing, duplicate keys refused
    return parse_json_text(
        text,
        lambda key, reason: SceneFormatError(path, "<file>" if key == "<document>" else key, reason),
        MAX_JSON_DEPTH,
    )


def scene_to_json_dict(m: MetricScene, lane_graph: Any = None) -> Dict[str, Any]:
    """Export a MetricScene as pdm-scene/1 (objects at 0.1 s, 51 frames; polygons already radius-filtered).
    ``lane_graph`` (scenes/lane_graph.py ``LaneGraph``, optional) becomes the top-level ``lane_graph`` block; its
    polygons the radius-filtered map lacks are appended to ``map.polygons`` (``lane_graph_map_polygons``), where
    the importer's drivable map leaves them out again."""
    polys = _map_polygons_json(m)
    out = {
        "format": FORMAT,
        "name": m.token,
        "token": m.token,
        "log_name": m.log_name,
        "family": m.family,
        "reference_origin": m.reference_origin,
        "description": f"exported by navsim-drivedpo ({m.family or 'scene'})",
        "ego": {
            "time_us": int(m.ego.time_us),
            "rear_axle": dict(zip(("x", "y", "heading"), map(float, m.ego.rear_axle))),
            "velocity": dict(zip(("x", "y"), map(float, m.ego.velocity))),
            "acceleration": dict(zip(("x", "y"), map(float, m.ego.acceleration))),
            "tire_steering_angle": 0.0,
        },
        "vehicle": {
            "vehicle_name": "pacifica",
            "vehicle_type": "gen1",
            "width": PACIFICA_WIDTH,
            "front_length": PACIFICA_FRONT_LENGTH,
            "rear_length": PACIFICA_REAR_LENGTH,
            "wheel_base": PACIFICA_WHEEL_BASE,
            "cog_position_from_rear_axle": 1.67,
            "height": 1.777,
        },
        "map": {"radius": float(m.map_radius), "polygons": polys},
        "route": {"roadblock_ids": list(m.route_roadblock_ids), "lane_ids": list(m.route_lane_ids)},
        "centerline": np.asarray(m.centerline).tolist(),
        "traffic_lights": {"interval_s": 0.1, "red_lane_connector_ids": [list(x) for x in m.red_light_lane_connectors]},
        "tracked_objects": {"interval_s": 0.1, "frames": _object_frames_json(m)},
        "reference_trajectory": {
            "interval_s": 0.1,
            "columns": list(REFERENCE_COLUMNS),
            "states": np.asarray(m.reference).tolist(),
        },
    }
    if getattr(m, "v2", None) is not None:
        from .v2_block import v2_block_to_json

        out["navsim_v2"] = v2_block_to_json(m.v2)
    if lane_graph is not None:
        from .lane_graph import LANE_GRAPH_KEY, lane_graph_map_polygons, lane_graph_to_json

        polys.extend(lane_graph_map_polygons(lane_graph, polys))
        out[LANE_GRAPH_KEY] = lane_graph_to_json(lane_graph)
    return out


def _map_polygons_json(m: MetricScene) -> List[Dict[str, Any]]:
    """``map.polygons`` of the export: the map's polygons, then the parent roadblock connector of each lane
    connector (the importer keeps a lane connector only with its parent), as the connector's own ring."""
    polys = []
    for tok, layer, rb, ext in zip(m.map.tokens, m.map.layers, m.map.roadblock_ids, m.map.exteriors):
        e = {"token": tok, "layer": layer, "exterior": np.asarray(ext).tolist()}
        if rb:
            e["roadblock_id"] = rb
        polys.append(e)
    parents = {}
    for tok, layer, rb, ext in zip(m.map.tokens, m.map.layers, m.map.roadblock_ids, m.map.exteriors):
        if layer == "LANE_CONNECTOR" and rb and rb not in parents:
            parents[rb] = ext
    for rb, ext in parents.items():
        polys.append({"token": rb, "layer": "ROADBLOCK_CONNECTOR", "exterior": np.asarray(ext).tolist()})
    return polys


def _object_frames_json(m: MetricScene) -> List[List[Dict[str, Any]]]:
    """``tracked_objects.frames``: per 10 Hz observation step, the objects present (global pose [m, rad], box
    size [m], velocity [m/s])."""
    frames = []
    for t in range(NUM_OBS_STEPS):
        fr = []
        for i, tok in enumerate(m.objects.tokens):
            if m.objects.present[i, t]:
                x, y, h = m.objects.poses[i, t]
                fr.append(
                    {
                        "token": tok,
                        "type": m.objects.types[i],
                        "x": float(x),
                        "y": float(y),
                        "heading": float(h),
                        "length": float(m.objects.sizes[i, 0]),
                        "width": float(m.objects.sizes[i, 1]),
                        "height": float(m.objects.sizes[i, 2]),
                        "vx": float(m.objects.velocities[i, t, 0]),
                        "vy": float(m.objects.velocities[i, t, 1]),
                    }
                )
        frames.append(fr)
    return frames


def load_metric_scene(path: str) -> MetricScene:
    """The MetricScene of a pdm-scene/1 JSON file (by the ``.json`` suffix) or of a ``*.scene.npz`` file."""
    if path.endswith(".json"):
        return load_scene_json(path)
    from .io import load_scene

    return load_scene(path, with_sensors=False).metric


def save_scene_json(path: str, m: MetricScene, lane_graph: Any = None) -> None:
    """Write a MetricScene (and its optional lane graph) as a pdm-scene/1 JSON file (atomically)."""
    from ..common.atomic import atomic_write_json

    atomic_write_json(path, scene_to_json_dict(m, lane_graph))
