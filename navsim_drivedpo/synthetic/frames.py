"""One frame of a synthetic world as a scene file's record: a LocalWorld placed in global (UTM-like) coordinates
and turned into a NAVSIM-shaped sensor Scene (4 history and 10 future frames at 2 Hz, annotations, ego status,
traffic lights, rendered sensors) plus its MetricScene (map, objects at 10 Hz, PDM-Closed reference, centreline,
human trajectory, NAVSIM v2 block) and lane graph. The suite generator (``synthetic/generator.py``) and the
two-stage frames (``synthetic/two_stage.py``) build their records here."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..common import dataclasses as nd
from ..scenes.io import SceneRecord
from ..scenes.lane_graph import LaneGraph
from ..scenes.map_builder import RawMapObject, build_drivable_map
from ..scenes.metric_scene import NUM_OBS_STEPS, EgoState, MetricScene
from ..scenes.observation import GlobalBox, interpolate_observation
from ..scenes.v2_block import V2Block
from .render import history_sensors
from .sensors import raycast_lidar
from .world import DEFAULT_SPEED_LIMIT_MPS, EGO_D, FRAME_IDX, LocalWorld

NUM_HISTORY = 4
NUM_FUTURE = 10


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


@dataclass
class Placement:
    """Local -> global rigid transform."""

    x0: float
    y0: float
    theta: float

    def pose(self, p: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.theta), np.sin(self.theta)
        x = c * p[..., 0] - s * p[..., 1] + self.x0
        y = s * p[..., 0] + c * p[..., 1] + self.y0
        return np.stack([x, y, _wrap(p[..., 2] + self.theta)], -1)

    def xy(self, p: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.theta), np.sin(self.theta)
        return np.stack([c * p[..., 0] - s * p[..., 1] + self.x0, s * p[..., 0] + c * p[..., 1] + self.y0], -1)


def _to_ego(pose_global: np.ndarray, origin: np.ndarray) -> np.ndarray:
    c, s = np.cos(origin[2]), np.sin(origin[2])
    dx, dy = pose_global[..., 0] - origin[0], pose_global[..., 1] - origin[1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, _wrap(pose_global[..., 2] - origin[2])], -1)


def _velocities(poses: np.ndarray) -> np.ndarray:
    """Global (66, 2) velocities from positions on T10 (central differences)."""
    return np.gradient(poses[:, :2], 0.1, axis=0)


def driving_command(route_xy_ego: np.ndarray) -> np.ndarray:
    """NAVSIM/OpenScene rule: the route point 20 m ahead; lateral y >= 2 m -> left, <= -2 m -> right."""
    d = np.linalg.norm(np.diff(route_xy_ego, axis=0), axis=1)
    ahead = route_xy_ego[:, 0] > 0
    cum = np.concatenate([[0.0], np.cumsum(d)])
    start = int(np.argmax(ahead)) if ahead.any() else 0
    idx = np.searchsorted(cum, cum[start] + 20.0)
    if idx >= len(route_xy_ego):
        return np.array([0, 0, 0, 1], np.int64)
    y = route_xy_ego[idx, 1]
    return np.array([1, 0, 0, 0] if y >= 2.0 else [0, 0, 1, 0] if y <= -2.0 else [0, 1, 0, 0], np.int64)


def frame_token(base: str, k: int, special: Dict[int, str]) -> str:
    """Token of the 2 Hz log frame ``k`` (t = -1.5 + 0.5 k s on the world's clock) of the log keyed by ``base``:
    ``special[k]`` where given (the scene tokens), else ``sha1("base:k")[:16]`` (for the original log this is
    the scheme of every suite: frame 3 (t = 0) is the scene token, frame 2 (t = -0.5 s) the previous frame)."""
    return special.get(k, hashlib.sha1(f"{base}:{k}".encode()).hexdigest()[:16])


def frame_record(
    world: LocalWorld,
    token: str,
    log_name: str,
    place: Placement,
    t0_us: int,
    i_cur: int,
    rng: Optional[np.random.Generator] = None,
    with_sensors: bool = True,
    log_base: Optional[str] = None,
    log_tokens: Optional[Dict[int, str]] = None,
    synthetic: bool = False,
    extra: Optional[Dict[str, Any]] = None,
) -> SceneRecord:
    """The record of the frame at grid step ``i_cur`` of ``world`` (its current frame; 4 history frames at
    i_cur - 15 .. i_cur and 10 future frames to i_cur + 50, 2 Hz, all on the world's grid), placed by ``place``,
    the world's t = 0 at ``t0_us`` [us]. ``rng``: the scene generator's (the now frame only: the legacy LiDAR
    ray cast consumes its draws); ``log_base`` / ``log_tokens``: the frame tokens' log (:func:`frame_token`;
    default ``token`` with ``{3: token}``); ``synthetic``: a second-stage frame (``navsim_v2.synthetic``, no
    human trajectory in the block); ``extra``: merged into ``metric.extra``."""
    if i_cur - 15 < 0 or i_cur + 50 >= world.grid.n:
        raise ValueError(f"frame_record: step {i_cur} needs 1.5 s of history and 5 s of future on the grid")
    i_w0 = world.grid.i0  # grid step of the world's t = 0 (the timestamps' origin)
    frame_idx = i_cur + np.arange(-15, 51, 5)  # (14,) grid steps of the frames (FRAME_IDX for the now frame)
    k_of = (frame_idx - i_w0 + 15) // 5  # frame numbers on the world's 2 Hz clock (0 .. 13 for the now frame)
    ego_g = place.pose(world.ego_poses)  # (N, 3) global rear axle
    vel_g = _velocities(ego_g)
    acc_g = np.gradient(vel_g, 0.1, axis=0)
    raw_map = [RawMapObject(o.token, o.layer, place.xy(o.exterior), o.roadblock_id) for o in world.map_objects]
    actors_g = [(a, place.pose(a.poses), _velocities(place.pose(a.poses))) for a in world.actors]
    special = {int(k_of[NUM_HISTORY - 1]): token} if log_tokens is None else dict(log_tokens)
    frame_tokens = [frame_token(token if log_base is None else log_base, int(k), special) for k in k_of]
    frame_tokens[NUM_HISTORY - 1] = token
    route = _route_at(world, i_cur, i_w0)
    route_xy_g = place.xy(np.concatenate([route.xy, np.zeros((len(route.xy), 1))], 1))
    route_ego = _to_ego(np.concatenate([route_xy_g, np.zeros((len(route_xy_g), 1))], 1), ego_g[i_cur])[:, :2]
    command = driving_command(route_ego)
    frames: List[Any] = []
    global_frames: List[List[GlobalBox]] = []
    for k, i in enumerate(frame_idx):
        origin = ego_g[i]
        ann, gboxes = _annotations(actors_g, i, origin)
        global_frames.append(gboxes)
        if k == NUM_HISTORY - 1 and rng is not None:
            # the legacy ray cast only consumes the scene generator's draws it always did (redraws stay as they were)
            bx = np.array(
                [[*_to_ego(pg[i], origin), a.size[0], a.size[1], a.size[2]] for a, pg, _ in actors_g if a.present[i]]
            ).reshape(-1, 6)
            raycast_lidar(bx, None, rng)
        frames.append(
            nd.Frame(
                token=frame_tokens[k],
                timestamp=t0_us + (int(i) - i_w0) * 100_000,
                roadblock_ids=list(world.route_roadblock_ids),
                traffic_lights=[(lc, lc in world.red_lane_connectors[i]) for lc in world.all_lane_connectors],
                annotations=ann,
                ego_status=_ego_status(origin, vel_g[i], acc_g[i], command),
                lidar=nd.Lidar(None),
                cameras=nd.empty_cameras(),
            )
        )
    scene = nd.Scene(scene_metadata=_scene_metadata(token, log_name), map_api=None, frames=frames)
    if with_sensors:
        attach_sensors(scene, world, token, frame_idx[:NUM_HISTORY])
    metric = _metric_scene(
        world, place, scene, token, log_name, t0_us, i_cur, ego_g, vel_g, acc_g, raw_map, route, global_frames
    )
    metric.extra = {"promises": _jsonable(world.promises), **(_jsonable(extra) if extra else {})}
    metric.v2 = navsim_v2_block(scene, metric.human_trajectory, synthetic=synthetic)
    # the reference is what NAVSIM's metric caching would store: PDM-Closed, seeing the current frame's objects
    from ..planning.pdm_closed import with_pdm_closed_reference

    current = {b.token for b in global_frames[NUM_HISTORY - 1]}
    mask = np.array([t in current for t in metric.objects.tokens], dtype=bool)
    return SceneRecord(with_pdm_closed_reference(metric, current_mask=mask), scene, lane_graph_of(world, place))


def _scene_metadata(token: str, log_name: str) -> Any:
    """NAVSIM's SceneMetadata of a synthetic scene (4 history, 10 future frames; initial token = scene token)."""
    return nd.SceneMetadata(
        log_name=log_name,
        scene_token=hashlib.sha1(f"scene:{token}".encode()).hexdigest()[:16],
        map_name="synthetic",
        initial_token=token,
        num_history_frames=NUM_HISTORY,
        num_future_frames=NUM_FUTURE,
    )


def _route_at(world: LocalWorld, i_cur: int, i_w0: int):
    """The route of the frame at grid step ``i_cur``: the world's route for the now frame (as every suite); for
    later frames the lane the human is in (``world.route_lateral``, a lateral offset [m])."""
    route = world.route_path
    if i_cur != i_w0 and world.route_lateral is not None and world.route_lateral[i_cur] != 0.0:
        off = float(world.route_lateral[i_cur])
        shifted = route.pose(route.s, off)
        route = dataclasses.replace(route, xy=shifted[:, :2].copy(), heading=shifted[:, 2].copy())
    return route


def _annotations(actors_g: list, i: int, origin: np.ndarray) -> Tuple[Any, List[GlobalBox]]:
    """``(annotations, global boxes)`` of the actors present at grid step ``i``: NAVSIM-shaped boxes and
    velocities in the ego frame of ``origin`` (global rear-axle pose), and each box as NAVSIM rebuilds it in
    the global frame from that ego pose (``annotations_to_detection_tracks``)."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    boxes, names, vels, toks, gboxes = [], [], [], [], []
    for a, pg, vg in actors_g:
        if not a.present[i]:
            continue
        local = _to_ego(pg[i], origin)
        is_static = a.type not in ("VEHICLE", "PEDESTRIAN", "BICYCLE")
        v = np.zeros(2) if is_static else vg[i]
        v_local = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])
        boxes.append([local[0], local[1], a.size[2] / 2, a.size[0], a.size[1], a.size[2], local[2]])
        names.append(a.type.lower())
        vels.append([v_local[0], v_local[1], 0.0])
        toks.append(a.token)
        gx = c * local[0] - s * local[1] + origin[0]
        gy = s * local[0] + c * local[1] + origin[1]
        gv = (c * v_local[0] - s * v_local[1], s * v_local[0] + c * v_local[1])
        gboxes.append(
            GlobalBox(
                a.token,
                a.type,
                gx,
                gy,
                float(_wrap(local[2] + origin[2])),
                a.size[0],
                a.size[1],
                a.size[2],
                gv[0],
                gv[1],
            )
        )
    ann = nd.Annotations(
        np.asarray(boxes, np.float64).reshape(-1, 7),
        names,
        np.asarray(vels, np.float64).reshape(-1, 3),
        [t + "_inst" for t in toks],
        toks,
    )
    return ann, gboxes


def _ego_status(origin: np.ndarray, vel: np.ndarray, acc: np.ndarray, command: np.ndarray) -> Any:
    """NAVSIM's EgoStatus of a frame: the global rear-axle pose, float32 velocity [m/s] and acceleration
    [m/s^2] in the ego frame of ``origin``, the driving command."""
    c, s = np.cos(origin[2]), np.sin(origin[2])
    v_ego = np.array([c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1]], np.float32)
    a_ego = np.array([c * acc[0] + s * acc[1], -s * acc[0] + c * acc[1]], np.float32)
    return nd.EgoStatus(
        ego_pose=origin.copy(),
        ego_velocity=v_ego,
        ego_acceleration=a_ego,
        driving_command=command.copy(),
        in_global_frame=True,
    )


def _metric_scene(
    world: LocalWorld,
    place: Placement,
    scene: Any,
    token: str,
    log_name: str,
    t0_us: int,
    i_cur: int,
    ego_g: np.ndarray,
    vel_g: np.ndarray,
    acc_g: np.ndarray,
    raw_map: List[RawMapObject],
    route: Any,
    global_frames: List[List[GlobalBox]],
) -> MetricScene:
    """The scoring world of the frame at grid step ``i_cur`` (its ``extra`` and ``v2`` set by the caller): the
    current ego state, the drivable map within 100 m, the objects of the current and future frames interpolated
    to 10 Hz, the expert reference (before PDM-Closed replaces it), the centreline and the human trajectory."""
    i_w0 = world.grid.i0
    cur_pose = ego_g[i_cur]
    cur = scene.frames[NUM_HISTORY - 1].ego_status
    t_cur_us = t0_us + (i_cur - i_w0) * 100_000
    ego = EgoState(
        t_cur_us,
        cur_pose.copy(),
        np.asarray(cur.ego_velocity, np.float64),
        np.asarray(cur.ego_acceleration, np.float64),
    )
    center = cur_pose[:2] + EGO_D * np.array([np.cos(cur_pose[2]), np.sin(cur_pose[2])])
    dmap = build_drivable_map(raw_map, center, 100.0)
    objects = interpolate_observation(global_frames[NUM_HISTORY - 1 :], np.arange(NUM_FUTURE + 1) * 0.5)
    # expert reference at 10 Hz, 0..5 s: x, y, heading, vx, vy (ego frame of each state), ax, ay, steering 0
    ref = np.zeros((NUM_OBS_STEPS, 8))
    ref[:, :3] = ego_g[i_cur : i_cur + NUM_OBS_STEPS]
    for j in range(NUM_OBS_STEPS):
        h = ego_g[i_cur + j, 2]
        c, s = np.cos(h), np.sin(h)
        vx, vy, ax, ay = vel_g[i_cur + j, 0], vel_g[i_cur + j, 1], acc_g[i_cur + j, 0], acc_g[i_cur + j, 1]
        ref[j, 3:5] = (c * vx + s * vy, -s * vx + c * vy)
        ref[j, 5:7] = (c * ax + s * ay, -s * ax + c * ay)
    ref[0, :3] = ego.rear_axle
    s_cur = 0.0  # route arc length of the ego (the now frame: 0 by construction, as every suite)
    if i_cur != i_w0:
        s_cur = float(route.s[np.argmin(np.linalg.norm(route.xy - world.ego_poses[i_cur, :2], axis=1))])
    keep = (route.s >= s_cur - 20.0) & (route.s <= s_cur + 160.0)
    centerline = place.pose(np.concatenate([route.xy[keep], route.heading[keep, None]], 1))[::2]
    human = scene.get_future_trajectory(8).poses
    red = [list(world.red_lane_connectors[i_cur + j]) for j in range(NUM_OBS_STEPS)]
    return MetricScene(
        token=token,
        log_name=log_name,
        ego=ego,
        map=dmap,
        route_lane_ids=world.route_lane_ids(),
        route_roadblock_ids=list(world.route_roadblock_ids),
        centerline=centerline,
        objects=objects,
        red_light_lane_connectors=red,
        reference=ref,
        reference_origin="expert",
        human_trajectory=np.asarray(human, np.float64),
        map_radius=100.0,
        family=world.family,
    )


def lane_graph_of(world: LocalWorld, place: Placement) -> LaneGraph:
    """The world's lane graph in global coordinates (scenes/lane_graph.py): every LANE / LANE_CONNECTOR of the
    whole map (not radius-filtered), in map order, with its baseline (``world.lane_baselines``: the midline in
    driving direction, ~1 m spacing) and speed limit (``world.speed_limits``, else ``DEFAULT_SPEED_LIMIT_MPS``), and
    every INTERSECTION polygon."""
    tokens, layers, polys, bases, speeds, inters = [], [], [], [], [], []
    for o in world.map_objects:
        if o.layer == "INTERSECTION":
            inters.append(place.xy(np.asarray(o.exterior, np.float64)))
        elif o.layer in ("LANE", "LANE_CONNECTOR"):
            if o.token not in world.lane_baselines:
                raise ValueError(f"lane_graph_of: {world.family} lane '{o.token}' has no baseline")
            tokens.append(o.token)
            layers.append(o.layer)
            polys.append(place.xy(np.asarray(o.exterior, np.float64)))
            bases.append(place.xy(np.asarray(world.lane_baselines[o.token], np.float64)))
            speeds.append(float(world.speed_limits.get(o.token, DEFAULT_SPEED_LIMIT_MPS)))
    return LaneGraph(tokens, layers, polys, bases, np.asarray(speeds, np.float64), inters)


def navsim_v2_block(scene: Any, human: np.ndarray, synthetic: bool = False) -> V2Block:
    """What NAVSIM v2.2's metric caching adds for the EPDMS (scenes/v2_block.py), as it builds it from a log: the
    ego history from the scene's history frames (t = -1.5 .. 0 s at 2 Hz: global rear-axle pose, float32 ego-frame
    velocity / acceleration), for history comfort; the human future (8 poses at 0.5 s, ego frame), scored alone for
    the human-agent filter (the frame is an original one). No previous frame (EC is left out). ``synthetic``: a
    second-stage frame (``scene_type`` synthetic): no human trajectory, no human filter."""
    rows = []
    for f in scene.frames[: scene.scene_metadata.num_history_frames]:
        st = f.ego_status
        rows.append(
            [
                float(f.timestamp),
                *map(float, st.ego_pose),
                *map(float, st.ego_velocity),
                *map(float, st.ego_acceleration),
            ]
        )
    if synthetic:
        return V2Block(ego_history=np.asarray(rows, np.float64), human_trajectory=None, synthetic=True)
    return V2Block(ego_history=np.asarray(rows, np.float64), human_trajectory=np.asarray(human, np.float64))


def attach_sensors(scene, world: LocalWorld, token: str, frame_idx: Optional[np.ndarray] = None) -> None:
    """Put the rendered cameras and road-aware LiDAR on the history frames of ``scene`` (in place); ``frame_idx``:
    the grid steps of the history frames (default ``FRAME_IDX[:4]``, the now frame on T10)."""
    idx = FRAME_IDX[:NUM_HISTORY] if frame_idx is None else frame_idx
    for k, (pc, cams) in enumerate(history_sensors(world, token, idx)):
        scene.frames[k].lidar = nd.Lidar(pc)
        scene.frames[k].cameras = nd.Cameras(**cams)


def _jsonable(d: Dict) -> Dict:
    return json.loads(json.dumps(d, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
