"""Turn a LocalWorld into a NAVSIM-shaped Scene + MetricScene, and generate seeded suites with a manifest.

Global placement: the local world is rotated by a random heading and shifted to UTM-like coordinates
(x ~ 3e5..7e5 m, y ~ 3.9e6..4.1e6 m), so float64 precision matters exactly as with real logs.
Scene layout: 4 history frames (t = -1.5 .. 0 s) and 10 future frames (0.5 .. 5.0 s) at 2 Hz; every history
frame carries a LiDAR point cloud (kerbs, lane-marking intensity) and rendered cam_l0 / cam_f0 / cam_r0 images
(``render.py``, ``cameras.py``); future frames have no sensors. Sensors draw their random numbers from a
generator seeded by the scene token, never from the scene generator's, so they do not change the metric scene.
The reference trajectory is PDM-Closed's plan (``navsim_drivedpo.planning``), as NAVSIM's metric caching
stores it (``reference_origin = "pdm_closed"``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import zlib
import json
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..common import dataclasses as nd
from ..scenes.io import MANIFEST_NAME as MANIFEST
from ..scenes.io import SCENE_SUFFIX, SceneRecord, save_scene
from ..scenes.lane_graph import LaneGraph
from ..scenes.map_builder import RawMapObject, build_drivable_map
from ..scenes.metric_scene import NUM_OBS_STEPS, EgoState, MetricScene
from ..scenes.observation import GlobalBox, interpolate_observation
from ..scenes.v2_block import V2Block
from .families import FAMILIES
from .render import history_sensors
from .sensors import raycast_lidar
from .world import DEFAULT_SPEED_LIMIT_MPS, EGO_D, FRAME_IDX, LocalWorld

NUM_HISTORY = 4
NUM_FUTURE = 10
MAX_REDRAWS = 50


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


def world_to_record(
    world: LocalWorld, token: str, log_name: str, rng: np.random.Generator, with_sensors: bool = True
) -> SceneRecord:
    """The scene files' record of ``world``; ``with_sensors=False`` leaves the history sensors to
    :func:`attach_sensors` (the generator renders them only for an accepted draw). The record's lane graph is
    the world's (:func:`lane_graph_of`; written to the file only when the suite asks for it)."""
    place, t0_us = draw_placement(rng)
    return frame_record(world, token, log_name, place, t0_us, world.grid.i0, rng=rng, with_sensors=with_sensors)


def draw_placement(rng: np.random.Generator) -> Tuple[Placement, int]:
    """The local -> global placement and the time of t = 0 [us] of a scene (the generator's next draws)."""
    place = Placement(float(rng.uniform(3e5, 7e5)), float(rng.uniform(3.9e6, 4.1e6)), float(rng.uniform(-np.pi, np.pi)))
    t0_us = 1_620_000_000_000_000 + int(rng.integers(0, 10**12))
    return place, t0_us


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
    frames = []
    special = {int(k_of[NUM_HISTORY - 1]): token} if log_tokens is None else dict(log_tokens)
    base = token if log_base is None else log_base
    frame_tokens = [frame_token(base, int(k), special) for k in k_of]
    frame_tokens[NUM_HISTORY - 1] = token
    route = world.route_path  # the now frame: as every suite; later frames: the lane the human is in (route_lateral)
    if i_cur != i_w0 and world.route_lateral is not None and world.route_lateral[i_cur] != 0.0:
        off = float(world.route_lateral[i_cur])
        shifted = route.pose(route.s, off)
        route = dataclasses.replace(route, xy=shifted[:, :2].copy(), heading=shifted[:, 2].copy())
    route_xy_g = place.xy(np.concatenate([route.xy, np.zeros((len(route.xy), 1))], 1))
    cur_pose = ego_g[i_cur]
    route_ego = _to_ego(np.concatenate([route_xy_g, np.zeros((len(route_xy_g), 1))], 1), cur_pose)[:, :2]
    command = driving_command(route_ego)
    global_frames: List[List[GlobalBox]] = []
    for k, i in enumerate(frame_idx):
        origin = ego_g[i]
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
            # global box as NAVSIM rebuilds it from the frame's ego pose (annotations_to_detection_tracks)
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
        global_frames.append(gboxes)
        ann = nd.Annotations(
            np.asarray(boxes, np.float64).reshape(-1, 7),
            names,
            np.asarray(vels, np.float64).reshape(-1, 3),
            [t + "_inst" for t in toks],
            toks,
        )
        v_ego = np.array([c * vel_g[i, 0] + s * vel_g[i, 1], -s * vel_g[i, 0] + c * vel_g[i, 1]], np.float32)
        a_ego = np.array([c * acc_g[i, 0] + s * acc_g[i, 1], -s * acc_g[i, 0] + c * acc_g[i, 1]], np.float32)
        status = nd.EgoStatus(
            ego_pose=origin.copy(),
            ego_velocity=v_ego,
            ego_acceleration=a_ego,
            driving_command=command.copy(),
            in_global_frame=True,
        )
        lidar, cams = nd.Lidar(None), nd.empty_cameras()
        if k == NUM_HISTORY - 1 and rng is not None:
            # the legacy ray cast only consumes the scene generator's draws it always did (redraws stay as they were)
            bx = np.array(
                [[*_to_ego(pg[i], origin), a.size[0], a.size[1], a.size[2]] for a, pg, _ in actors_g if a.present[i]]
            ).reshape(-1, 6)
            raycast_lidar(bx, None, rng)
        lights = [(lc, lc in world.red_lane_connectors[i]) for lc in world.all_lane_connectors]
        frames.append(
            nd.Frame(
                token=frame_tokens[k],
                timestamp=t0_us + (int(i) - i_w0) * 100_000,
                roadblock_ids=list(world.route_roadblock_ids),
                traffic_lights=lights,
                annotations=ann,
                ego_status=status,
                lidar=lidar,
                cameras=cams,
            )
        )
    md = nd.SceneMetadata(
        log_name=log_name,
        scene_token=hashlib.sha1(f"scene:{token}".encode()).hexdigest()[:16],
        map_name="synthetic",
        initial_token=token,
        num_history_frames=NUM_HISTORY,
        num_future_frames=NUM_FUTURE,
    )
    scene = nd.Scene(scene_metadata=md, map_api=None, frames=frames)
    if with_sensors:
        attach_sensors(scene, world, token, frame_idx[:NUM_HISTORY])

    cur = frames[NUM_HISTORY - 1].ego_status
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
    cl_local = route
    s_cur = 0.0  # route arc length of the ego (the now frame: 0 by construction, as every suite)
    if i_cur != i_w0:
        s_cur = float(cl_local.s[np.argmin(np.linalg.norm(cl_local.xy - world.ego_poses[i_cur, :2], axis=1))])
    keep = (cl_local.s >= s_cur - 20.0) & (cl_local.s <= s_cur + 160.0)
    centerline = place.pose(np.concatenate([cl_local.xy[keep], cl_local.heading[keep, None]], 1))[::2]
    human = scene.get_future_trajectory(8).poses
    red = [list(world.red_lane_connectors[i_cur + j]) for j in range(NUM_OBS_STEPS)]
    metric = MetricScene(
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
        extra={"promises": _jsonable(world.promises), **(_jsonable(extra) if extra else {})},
        v2=navsim_v2_block(scene, human, synthetic=synthetic),
    )
    # the reference is what NAVSIM's metric caching would store: PDM-Closed, seeing the current frame's objects
    from ..planning.pdm_closed import with_pdm_closed_reference

    current = {b.token for b in global_frames[NUM_HISTORY - 1]}
    mask = np.array([t in current for t in metric.objects.tokens], dtype=bool)
    return SceneRecord(with_pdm_closed_reference(metric, current_mask=mask), scene, lane_graph_of(world, place))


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


def scene_token(seed: int, index: int, family: str) -> str:
    return hashlib.sha1(f"drivedpo-synthetic:{seed}:{index}:{family}".encode()).hexdigest()[:16]


# 70 / 15 / 15 within every family, interleaved so that small suites get every split early
SPLIT_PATTERN = tuple("test" if k in (3, 10, 17) else "val" if k in (6, 13, 19) else "train" for k in range(20))


def split_of(seed: int, family_index: int) -> str:
    """Split of the ``family_index``-th scene of a family: a fixed 70/15/15 pattern over every 20 scenes of
    each family (so every split holds every family), rotated by the seed."""
    return SPLIT_PATTERN[(family_index + 7 * seed) % len(SPLIT_PATTERN)]


def generate_scene(family: str, seed: int, index: int) -> SceneRecord:
    """The scene ``index`` of family ``family`` for suite seed ``seed`` (deterministic)."""
    return accepted_draw(family, seed, index)[0]


def accepted_draw(family: str, seed: int, index: int) -> Tuple[SceneRecord, LocalWorld, Dict[str, Any]]:
    """(record, world, scene generator state before the accepted world was drawn) of :func:`generate_scene`: the
    state replays the same draws on another time grid (``synthetic/two_stage.py``)."""
    if family not in FAMILIES:
        raise ValueError(f"family: unknown '{family}' (known: {', '.join(FAMILIES)})")
    rng = np.random.default_rng([seed, index, 1, zlib.crc32(family.encode())])
    token = scene_token(seed, index, family)
    for _ in range(MAX_REDRAWS):
        state = rng.bit_generator.state
        world = FAMILIES[family](rng)
        if world is None:
            continue
        record = world_to_record(world, token, f"synthetic-{family}-s{seed}", rng, with_sensors=False)
        if human_scores_safe(record.metric):
            attach_sensors(record.scene, world, token)
            return record, world, state
    raise RuntimeError(
        f"family '{family}' produced no safe human trajectory in {MAX_REDRAWS} draws (seed {seed}, index {index})"
    )


def human_scores_safe(metric: MetricScene) -> bool:
    """The human trajectory, tracked and scored exactly as a submission (PDM score, 8 poses at 0.5 s), has
    no at-fault collision and stays in the drivable area: the expert is safe by the metric it teaches."""
    from ..scoring import score_candidates

    r = score_candidates(metric, metric.human_trajectory[None], 0.5)
    return bool(r.nc[0] == 1.0 and r.dac[0] == 1.0)


def generate_suite(
    out_dir: str,
    n: int,
    seed: int = 0,
    families: Optional[Sequence[str]] = None,
    progress: bool = True,
    force: bool = False,
    lane_graph: bool = False,
    two_stage: int = 0,
) -> List[Dict]:
    """Write ``n`` scenes (families round-robin) under ``out_dir/<split>/`` and ``out_dir/manifest.json``.

    Resumable: scenes whose file exists are not regenerated (their content is determined by the seed). A folder
    holding scene files of another suite is refused unless ``force``, which removes its scene files first
    (``scenes.io.prepare_scene_dir``). ``lane_graph``: also write each scene's lane graph (off: the files are
    byte-identical to those of every earlier version). ``two_stage`` = K >= 1: navhard-style two-stage frames
    (``synthetic/two_stage.py``) -- for every scene its previous frame (t = -0.5 s) and K second-stage pairs
    (now2 at +4.0 s, previous2 at +3.5 s) under ``out_dir/two_stage/``, listed in the manifest with split
    ``"two_stage"`` (so no train / val / test selection, cache or anchor build sees them), every frame with its
    lane graph, and ``out_dir/two_stage_mapping.yaml`` (NAVSIM's ``reactive_all_mapping``). Returns the manifest
    entries."""
    from tqdm import tqdm

    from ..scenes.io import TWO_STAGE_DIR, prepare_scene_dir

    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"--n: the number of scenes must be a positive integer, got {n!r}")
    if isinstance(two_stage, bool) or not isinstance(two_stage, int) or two_stage < 0:
        raise ValueError(f"--two-stage: the number of second-stage pairs must be an integer >= 1, got {two_stage!r}")
    fams = list(families) if families else list(FAMILIES)
    for f in fams:
        if f not in FAMILIES:
            raise ValueError(f"--families: unknown family '{f}' (known: {', '.join(FAMILIES)})")
    plan = []
    for i in range(n):
        fam = fams[i % len(fams)]
        split = split_of(seed, i // len(fams))
        token = scene_token(seed, i, fam)
        plan.append((i, fam, split, token, os.path.join(split, token + SCENE_SUFFIX)))
    extra_files: Dict[str, List[str]] = {}
    if two_stage:
        from .two_stage import previous_token, synthetic_token

        for _, _, _, token, _ in plan:
            toks = [previous_token(token)] + [
                synthetic_token(token, j, role) for j in range(two_stage) for role in ("now", "previous")
            ]
            extra_files[token] = [os.path.join(TWO_STAGE_DIR, t + SCENE_SUFFIX) for t in toks]
    planned = [p[-1] for p in plan] + [f for fs in extra_files.values() for f in fs]
    prepare_scene_dir(out_dir, planned, force=force)
    os.makedirs(out_dir, exist_ok=True)
    entries, extra_entries, mapping = [], [], []
    for i, fam, split, token, rel in tqdm(plan, desc="scenes", unit="scene", disable=not progress):
        path = os.path.join(out_dir, rel)
        entry = {"token": token, "family": fam, "split": split, "index": i, "file": rel}
        if not two_stage:
            if not os.path.exists(path):
                rec = generate_scene(fam, seed, i)
                save_scene(path, rec if lane_graph else dataclasses.replace(rec, lane_graph=None))
        else:
            entry.update({"frame_type": "original", "stage": 1, "role": "now", "original_token": token, "time_s": 0.0})
            meta, item = _two_stage_files(out_dir, fam, seed, i, two_stage, path, extra_files[token])
            mapping.append(item)
            for f_rel, fields in zip(extra_files[token], meta):
                f_path = os.path.join(out_dir, f_rel)
                e = {"token": fields.pop("token"), "family": fam, "split": TWO_STAGE_DIR, "index": i, "file": f_rel}
                e.update({"bytes": os.path.getsize(f_path), "objects": _count_objects(f_path)})
                e.update(fields)
                e["original_split"] = split
                extra_entries.append(e)
        entry.update({"bytes": os.path.getsize(path), "objects": _count_objects(path)})
        # key order as every earlier manifest: token, family, split, index, file, bytes, objects (then the new ones)
        order = ["token", "family", "split", "index", "file", "bytes", "objects"]
        entries.append({k: entry[k] for k in order + [k for k in entry if k not in order]})
    manifest = {"format": "drivedpo-suite", "version": 1, "seed": seed, "n": n, "families": fams, "scenes": entries}
    from .two_stage import MAPPING_FILE, mapping_yaml

    mapping_path = os.path.join(out_dir, MAPPING_FILE)
    if two_stage:
        manifest["scenes"] = entries + extra_entries
        manifest["two_stage"] = {
            "pairs": two_stage,
            "mapping": MAPPING_FILE,
            "frames_dir": TWO_STAGE_DIR,
            "originals": len(entries),
            "frames": len(entries) + len(extra_entries),
        }
        from ..common.atomic import atomic_write_text

        atomic_write_text(mapping_path, mapping_yaml(mapping))
    elif os.path.isfile(mapping_path):
        os.unlink(mapping_path)  # a suite without the option has no mapping (left from an earlier two-stage run)
    tmp = os.path.join(out_dir, MANIFEST + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(manifest, fh, indent=1)
    os.replace(tmp, os.path.join(out_dir, MANIFEST))
    return manifest["scenes"]


def _has_lane_graph(path: str) -> bool:
    import zipfile

    with zipfile.ZipFile(path) as zf:
        return "lane_graph_speed_limits.npy" in zf.namelist()


def _two_stage_files(
    out_dir: str, family: str, seed: int, index: int, k: int, now_path: str, extra: List[str]
) -> Tuple[List[Dict[str, Any]], list]:
    """Write (or keep, when all exist and the now file has its lane graph) the now frame and the extra frames of
    one scene; returns (manifest fields of each extra frame in ``extra`` order, its mapping item)."""
    from ..scenes.io import load_scene
    from .two_stage import STAGE_TWO_NOW_S, STAGE_TWO_PREVIOUS_S, previous_token, synthetic_token

    paths = [os.path.join(out_dir, f) for f in extra]
    if all(os.path.exists(p) for p in paths) and os.path.exists(now_path) and _has_lane_graph(now_path):
        meta = []
        for p in paths:
            info = dict(load_scene(p, with_sensors=False).metric.extra["two_stage"])
            fields = {"token": os.path.basename(p)[: -len(SCENE_SUFFIX)], "frame_type": "original", "stage": 1}
            if info["stage"] == 2:
                fields["frame_type"], fields["stage"] = "synthetic", 2
            fields.update({"role": info["role"], "original_token": info["original_token"], "time_s": info["time_s"]})
            if "pair" in info:
                fields["pair"], fields["perturbation"] = info["pair"], info["perturbation"]
            meta.append(fields)
        token = scene_token(seed, index, family)
        pairs = [[synthetic_token(token, j, "now"), synthetic_token(token, j, "previous")] for j in range(k)]
        assert all(m["time_s"] in (-0.5, STAGE_TWO_NOW_S, STAGE_TWO_PREVIOUS_S) for m in meta)
        return meta, [token, previous_token(token), pairs]
    from .two_stage import generate_two_stage

    bundle = generate_two_stage(family, seed, index, k)
    save_scene(now_path, bundle.now)
    meta = []
    for f, p in zip(bundle.extra_frames(), paths):
        if os.path.basename(p) != f.token + SCENE_SUFFIX:
            raise RuntimeError(f"two-stage frame {f.token}: planned as {p}")
        save_scene(p, f.record)
        meta.append({"token": f.token, **f.manifest_fields(bundle.now.token)})
    return meta, bundle.mapping_entry()


def _count_objects(path: str) -> int:
    with np.load(path, allow_pickle=False) as z:
        return int(z["obj_sizes"].shape[0])
