"""NAVSIM v1.1 metric caches and scenes -> our MetricScene / NAVSIM-shaped dataclasses.

``load_metric_cache(path)`` reads a NAVSIM v1.1 ``metric_cache.pkl`` (an lzma-compressed pickle of
``navsim.planning.metric_caching.metric_cache.MetricCache``) and converts it into a ``MetricScene``.
Unpickling needs NAVSIM and nuPlan importable (the pickle references their classes): they are imported
lazily here and nowhere else in this package; without them a clear ImportError says what to install or
which checkout folders to pass (``navsim_root`` / ``nuplan_root``, or the environment variables
``DRIVEDPO_NAVSIM_ROOT`` / ``DRIVEDPO_NUPLAN_ROOT``).

Security note: unpickling runs code chosen by whoever wrote the file. This module unpickles **only** the
metric-cache files of the user's own NAVSIM installation (which NAVSIM itself reads the same way, with
``pickle.load``); never point it at files from untrusted sources. Nothing else in navsim-drivedpo
unpickles anything.

Conversion (docs/pdm_closed.md §Adapter):

* ``ego``: ``ego_state.time_point``, ``ego_state.rear_axle`` (already NAVSIM's footprint rear axle),
  rear-axle velocity / acceleration (float32 values, ego frame).
* ``reference``: the 51 sampled states of ``trajectory`` (x, y, heading, vx, vy, ax, ay, steering).
* ``objects``: the 51 occupancy maps of ``observation`` (membership -> ``present``; box centre and heading
  recovered from each box polygon; the pose of a track at its first appearance is taken from
  ``unique_objects``) with types, sizes and velocities from ``unique_objects`` (the cache keeps no
  per-step velocities: the first-appearance velocity, the only one the PDM score reads, fills every step).
* ``centerline``: ``centerline.discrete_path``; ``route_lane_ids``; the map from ``drivable_area_map``
  (tokens, layers, exterior rings; holes are dropped, parent roadblock ids are not in the cache: '').
* Not in a metric cache: red lights (empty), the human trajectory (approximated from the reference,
  ``extra["human_from"] = "reference"``), the route roadblocks (empty).

A NAVSIM **v2** metric cache (tags v2.0 … v2.2; recognised by its ``past_human_trajectory``) is converted the
same way plus what v2's EPDMS reads (docs/metric_sets.md, docs/pdms_v2.md): the observation's 41 occupancy maps
(0 … 4 s; later steps absent), the red lights of each step from the observation's traffic-light maps (tokens
``red_light_<lane connector id>`` -> ``red_light_lane_connectors``), and the ``v2`` block
(:class:`~navsim_drivedpo.scenes.v2_block.V2Block`): the ego history from ``past_human_trajectory`` (rear axles
inverted through the footprint round trip as for the ego, float32 velocities / accelerations), the human
trajectory (``human_trajectory.poses``, also the scene's ``human_trajectory``; None for synthetic frames) and
``scene_type``. A metric cache holds no previous frame: EC is left out.
"""

from __future__ import annotations

import csv
import glob
import lzma
import os
import sys
from pathlib import Path
from typing import Any, Iterator, List, Optional, Tuple

import numpy as np

from ..common.geometry import wrap_angle
from ..scenes.metric_scene import NUM_OBS_STEPS, EgoState, MapPolygons, MetricScene, TrackedObjects

METRIC_CACHE_FILE = "metric_cache.pkl"


def _ensure_navsim(navsim_root: Optional[str] = None, nuplan_root: Optional[str] = None) -> None:
    """Make ``navsim`` and ``nuplan`` importable (optionally from checkout folders) or raise ImportError."""
    for root in (
        navsim_root or os.environ.get("DRIVEDPO_NAVSIM_ROOT"),
        nuplan_root or os.environ.get("DRIVEDPO_NUPLAN_ROOT"),
    ):
        if root and os.path.isdir(root) and os.path.abspath(root) not in sys.path:
            sys.path.insert(0, os.path.abspath(root))
    try:
        import navsim.planning.metric_caching.metric_cache  # noqa: F401
        import nuplan.common.actor_state.ego_state  # noqa: F401
    except Exception as e:  # ImportError, or a broken nuPlan install
        raise ImportError(
            "reading NAVSIM metric caches needs NAVSIM v1.1 and nuplan-devkit importable (the cache is a pickle of "
            "their classes): install them, or pass navsim_root / nuplan_root (or set DRIVEDPO_NAVSIM_ROOT / "
            f"DRIVEDPO_NUPLAN_ROOT) = the folders that contain navsim/ and nuplan/ ({type(e).__name__}: {e})"
        ) from e
    import warnings

    warnings.filterwarnings("ignore", message=".*shapely.vectorized.*")


def read_metric_cache(path: str, navsim_root: Optional[str] = None, nuplan_root: Optional[str] = None) -> Any:
    """The NAVSIM ``MetricCache`` object of one file (lzma + pickle, as ``MetricCacheLoader.get_from_token``).
    Only for the user's own NAVSIM cache files (see the module's security note)."""
    _ensure_navsim(navsim_root, nuplan_root)
    import pickle

    with lzma.open(path, "rb") as fh:
        return pickle.load(fh)  # the user's own NAVSIM metric cache (trusted input, as in NAVSIM itself)


def _inverse_footprint(x: np.ndarray, y: np.ndarray, heading: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Rear-axle coordinates whose nuPlan footprint round trip gives back (x, y) exactly (NAVSIM stores the
    round-tripped rear axle; our scorer performs the round trip itself). Searched among the nearest
    floats (each coordinate independently); where none maps exactly, the stored value is kept."""
    from ..common.vehicle import footprint_round_trip

    x, y, heading = (np.atleast_1d(np.asarray(v, np.float64)) for v in (x, y, heading))
    ox, oy = x.copy(), y.copy()
    for target, out, axis in ((x, ox, 0), (y, oy, 1)):
        done = np.zeros(len(target), bool)
        cand = target.copy()
        for k in range(9):  # 0, +1, -1, +2, -2, ... ulps
            step = (k + 1) // 2 * (1 if k % 2 else -1)
            trial = target.copy()
            for _ in range(abs(step)):
                trial = np.nextafter(trial, np.inf if step > 0 else -np.inf)
            rt = footprint_round_trip(trial if axis == 0 else x, trial if axis == 1 else y, heading)[axis]
            hit = ~done & (rt == target)
            cand[hit] = trial[hit]
            done |= hit
        out[:] = cand
    return ox, oy


def _polygon_pose(poly) -> Tuple[float, float, float]:
    """Box centre and heading from a nuPlan OrientedBox polygon (FL, RL, RR, FR)."""
    c = np.asarray(poly.exterior.coords, dtype=np.float64)[:4]
    fl, rl, rr, fr = c
    center = (fl + rr) / 2.0
    heading = float(np.arctan2(fl[1] - rl[1], fl[0] - rl[0]))
    return float(center[0]), float(center[1]), heading


def observation_to_objects(observation: Any, num_steps: int = NUM_OBS_STEPS) -> TrackedObjects:
    """A NAVSIM ``PDMObservation`` (metric-cache form: 51 maps at 10 Hz) -> TrackedObjects."""
    unique = observation.unique_objects
    tokens = list(unique.keys())
    index = {t: i for i, t in enumerate(tokens)}
    O = len(tokens)
    present = np.zeros((O, num_steps), bool)
    poses = np.zeros((O, num_steps, 3))
    vel = np.zeros((O, num_steps, 2))
    types, sizes, v0 = [], np.zeros((O, 3)), np.zeros((O, 2))
    for i, t in enumerate(tokens):
        obj = unique[t]
        types.append(obj.tracked_object_type.name)
        sizes[i] = (obj.box.length, obj.box.width, obj.box.height)
        v = getattr(obj, "velocity", None)
        if v is not None:
            v0[i] = (v.x, v.y)
    seen = np.zeros(O, bool)
    for step in range(num_steps):
        occ = observation[step]
        for tok in occ.tokens:
            i = index.get(tok)
            if i is None:
                continue  # red lights are not tracked objects
            present[i, step] = True
            if not seen[i]:  # first appearance: the exact box pose of unique_objects
                c = unique[tok].box.center
                poses[i, step] = (c.x, c.y, c.heading)
                seen[i] = True
            else:
                poses[i, step] = _polygon_pose(occ[tok])
            vel[i, step] = v0[i]
    return TrackedObjects(tokens, types, present, poses, vel, sizes)


def _ego_from_cache(es: Any) -> EgoState:
    """Our EgoState (footprint-centre pose, rear-axle velocity / acceleration in the ego frame) of the cache's
    nuPlan ``EgoState``."""
    ra = es.rear_axle
    dyn = es.dynamic_car_state
    ex, ey = _inverse_footprint(ra.x, ra.y, ra.heading)
    return EgoState(
        int(es.time_point.time_us),
        np.array([ex[0], ey[0], ra.heading], np.float64),
        np.array([dyn.rear_axle_velocity_2d.x, dyn.rear_axle_velocity_2d.y], np.float64),
        np.array([dyn.rear_axle_acceleration_2d.x, dyn.rear_axle_acceleration_2d.y], np.float64),
    )


def _reference_states(mc: Any, ego: EgoState) -> np.ndarray:
    """(T, 8) reference (x, y, heading, vx, vy, ax, ay, steering; x / y inverted through the footprint) of the
    cache's ``trajectory``, on the 10 Hz grid from the ego time (resampled when the samples are off it)."""
    states = mc.trajectory.get_sampled_trajectory()
    times = np.array([s.time_point.time_us for s in states], np.int64)
    expect = ego.time_us + 100_000 * np.arange(len(states))
    if not np.array_equal(times, expect):
        # not on the 10 Hz grid from the ego time: resample (NAVSIM interpolates the same way when scoring)
        from nuplan.common.actor_state.state_representation import TimePoint

        end = int(mc.trajectory.end_time.time_us)
        grid = [int(t) for t in ego.time_us + 100_000 * np.arange(NUM_OBS_STEPS) if t <= end]
        states = [mc.trajectory.get_state_at_time(TimePoint(t)) for t in grid]
    ref = np.array(
        [
            [
                s.rear_axle.x,
                s.rear_axle.y,
                s.rear_axle.heading,
                s.dynamic_car_state.rear_axle_velocity_2d.x,
                s.dynamic_car_state.rear_axle_velocity_2d.y,
                s.dynamic_car_state.rear_axle_acceleration_2d.x,
                s.dynamic_car_state.rear_axle_acceleration_2d.y,
                s.tire_steering_angle,
            ]
            for s in states
        ],
        np.float64,
    )
    ref[:, 0], ref[:, 1] = _inverse_footprint(ref[:, 0], ref[:, 1], ref[:, 2])
    return ref


def _drivable_map(dm: Any) -> MapPolygons:
    """MapPolygons of the cache's ``drivable_area_map`` (exterior rings without the closing point; no holes, no
    parent roadblock ids: '')."""
    geoms = list(dm._geometries)
    return MapPolygons(
        [str(t) for t in dm.tokens],
        [t.name for t in dm.map_types],
        [""] * len(geoms),
        [np.asarray(g.exterior.coords, np.float64)[:-1] for g in geoms],
    )


def _human_from_reference(ego: EgoState, ref: np.ndarray) -> np.ndarray:
    """(8, 3) human trajectory approximated from the reference: its poses at 0.5 … 4 s (steps 5 … 40), in the ego
    frame (m, m, rad)."""
    idx = np.arange(5, 41, 5)
    c, s = np.cos(ego.rear_axle[2]), np.sin(ego.rear_axle[2])  # np.cos kept (not to_ego_frame's math.cos)
    dx, dy = ref[idx, 0] - ego.rear_axle[0], ref[idx, 1] - ego.rear_axle[1]
    dh = ref[idx, 2] - ego.rear_axle[2]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(dh)], -1)


def metric_cache_to_scene(mc: Any, token: Optional[str] = None, log_name: Optional[str] = None) -> MetricScene:
    """Convert a NAVSIM v1.1 ``MetricCache`` object into a MetricScene (see the module docstring)."""
    ego = _ego_from_cache(mc.ego_state)
    ref = _reference_states(mc, ego)
    dmap = _drivable_map(mc.drivable_area_map)
    centerline = np.array([[p.x, p.y, p.heading] for p in mc.centerline.discrete_path], np.float64)
    objects = None if is_v2_metric_cache(mc) else observation_to_objects(mc.observation)
    path = Path(str(getattr(mc, "file_path", "")))
    parts = path.parts
    token = token or (parts[-2] if len(parts) >= 2 else "metric_cache")
    log_name = log_name or (parts[-4] if len(parts) >= 4 else "")
    human = _human_from_reference(ego, ref)
    red: List[List[str]] = [[] for _ in range(NUM_OBS_STEPS)]
    extra = {"human_from": "reference", "source": "navsim-metric-cache", "file": str(path)}
    v2 = None
    if is_v2_metric_cache(mc):
        objects = observation_to_objects(mc.observation, num_steps=min(NUM_OBS_STEPS, V2_OBSERVATION_STEPS))
        objects = _pad_steps(objects, NUM_OBS_STEPS)
        red = _red_lights_v2(mc.observation, NUM_OBS_STEPS)
        v2 = _v2_block(mc)
        if v2.human_trajectory is not None:
            human = np.array(v2.human_trajectory, np.float64)
            extra["human_from"] = "human_trajectory"
        extra["source"] = "navsim-v2-metric-cache"
    return MetricScene(
        token=str(token),
        log_name=str(log_name),
        ego=ego,
        map=dmap,
        route_lane_ids=[str(x) for x in mc.route_lane_ids],
        route_roadblock_ids=[],
        centerline=centerline,
        objects=objects,
        red_light_lane_connectors=red,
        reference=ref,
        reference_origin="navsim",
        human_trajectory=human,
        map_radius=100.0,
        family="",
        extra=extra,
        v2=v2,
    )


#: occupancy maps of a NAVSIM v2.2 metric cache's observation: 0 … 4 s at 10 Hz
V2_OBSERVATION_STEPS = 41
RED_LIGHT_PREFIX = "red_light_"


def is_v2_metric_cache(mc: Any) -> bool:
    """True for a NAVSIM v2 ``MetricCache`` (it has ``past_human_trajectory``; v1.1's has not)."""
    return hasattr(mc, "past_human_trajectory") and hasattr(mc, "scene_type")


def _pad_steps(objects: TrackedObjects, num_steps: int) -> TrackedObjects:
    """TrackedObjects over ``num_steps`` (steps the observation does not cover: absent, zeros)."""
    O, T = objects.present.shape
    if T >= num_steps:
        return objects
    present = np.zeros((O, num_steps), bool)
    poses = np.zeros((O, num_steps, 3))
    vel = np.zeros((O, num_steps, 2))
    present[:, :T], poses[:, :T], vel[:, :T] = objects.present, objects.poses, objects.velocities
    return TrackedObjects(list(objects.tokens), list(objects.types), present, poses, vel, objects.sizes)


def _red_lights_v2(observation: Any, num_steps: int) -> List[List[str]]:
    """Per 10 Hz step, the lane connector ids NAVSIM v2's observation holds as red lights (its traffic-light
    occupancy maps: on-route connectors only, each 2 Hz status already held for its 0.5 s)."""
    out: List[List[str]] = [[] for _ in range(num_steps)]
    maps = getattr(observation, "_occupancy_maps_tl", None) or []
    for t, entry in enumerate(maps[:num_steps]):
        tokens = entry[0] if entry is not None else []
        out[t] = [str(tok)[len(RED_LIGHT_PREFIX) :] for tok in tokens if str(tok).startswith(RED_LIGHT_PREFIX)]
    return out


def _v2_block(mc: Any) -> Any:
    """The V2Block of a NAVSIM v2 metric cache (see the module docstring)."""
    from ..scenes.v2_block import V2Block

    rows = []
    past = mc.past_human_trajectory
    states = past.get_sampled_trajectory() if past is not None else []
    if len(states) >= 2:
        xs = np.array([st.rear_axle.x for st in states], np.float64)
        ys = np.array([st.rear_axle.y for st in states], np.float64)
        hs = np.array([st.rear_axle.heading for st in states], np.float64)
        ix, iy = _inverse_footprint(xs, ys, hs)
        for k, st in enumerate(states):
            d = st.dynamic_car_state
            rows.append(
                [
                    float(st.time_point.time_us),
                    float(ix[k]),
                    float(iy[k]),
                    float(hs[k]),
                    float(d.rear_axle_velocity_2d.x),
                    float(d.rear_axle_velocity_2d.y),
                    float(d.rear_axle_acceleration_2d.x),
                    float(d.rear_axle_acceleration_2d.y),
                ]
            )
    human = getattr(mc, "human_trajectory", None)
    poses = None if human is None else np.asarray(human.poses, np.float64)
    synthetic = getattr(getattr(mc, "scene_type", None), "name", "ORIGINAL") == "SYNTHETIC"
    hist = np.asarray(rows, np.float64).reshape(-1, 8)
    return V2Block(ego_history=hist, human_trajectory=poses, synthetic=synthetic)


def load_metric_cache(path: str, navsim_root: Optional[str] = None, nuplan_root: Optional[str] = None) -> MetricScene:
    """Read one NAVSIM v1.1 metric-cache file (``<cache>/<log>/unknown/<token>/metric_cache.pkl``) as a
    MetricScene. Needs NAVSIM + nuPlan importable; unpickles, so only for the user's own cache files."""
    mc = read_metric_cache(path, navsim_root, nuplan_root)
    p = Path(path)
    return metric_cache_to_scene(mc, token=p.parent.name, log_name=p.parents[2].name if len(p.parents) > 2 else "")


def metric_cache_paths(cache_dir: str) -> List[Tuple[str, str]]:
    """(token, path) pairs of a NAVSIM metric cache, as ``MetricCacheLoader``: the first file under
    ``<cache_dir>/metadata/`` whose name contains '.csv' (column ``file_name``, header skipped), token = the
    second-to-last path component. Without a metadata folder: ``*/*/*/metric_cache.pkl`` under cache_dir."""
    meta = os.path.join(cache_dir, "metadata")
    if os.path.isdir(meta):
        csvs = sorted(f for f in os.listdir(meta) if ".csv" in f)
        if csvs:
            with open(os.path.join(meta, csvs[0]), newline="") as fh:
                rows = list(csv.reader(fh))[1:]
            out = []
            for row in rows:
                if not row or not row[0]:
                    continue
                fp = row[0]
                if not os.path.isabs(fp) and not os.path.exists(fp):
                    fp = os.path.join(cache_dir, fp)
                out.append((Path(fp).parts[-2], fp))
            return out
    found = sorted(glob.glob(os.path.join(cache_dir, "*", "*", "*", METRIC_CACHE_FILE)))
    return [(Path(f).parts[-2], f) for f in found]


def load_metric_cache_dir(
    cache_dir: str, navsim_root: Optional[str] = None, nuplan_root: Optional[str] = None
) -> Iterator[Tuple[str, MetricScene]]:
    """Iterate (token, MetricScene) over a NAVSIM v1.1 metric-cache folder (see ``metric_cache_paths``)."""
    _ensure_navsim(navsim_root, nuplan_root)
    for token, path in metric_cache_paths(cache_dir):
        yield token, load_metric_cache(path)


def scene_from_navsim(navsim_scene: Any) -> Any:
    """A NAVSIM ``Scene`` as our NAVSIM-shaped ``Scene``. When NAVSIM is importable our dataclasses *are*
    NAVSIM's, so the object passes through unchanged; otherwise its fields are copied into the stand-ins."""
    from ..common import dataclasses as nd

    if isinstance(navsim_scene, nd.Scene):
        return navsim_scene
    md = navsim_scene.scene_metadata
    meta = nd.SceneMetadata(
        log_name=md.log_name,
        scene_token=md.scene_token,
        map_name=md.map_name,
        initial_token=md.initial_token,
        num_history_frames=md.num_history_frames,
        num_future_frames=md.num_future_frames,
    )
    frames = []
    for f in navsim_scene.frames:
        a, e = f.annotations, f.ego_status
        ann = nd.Annotations(
            np.asarray(a.boxes), list(a.names), np.asarray(a.velocity_3d), list(a.instance_tokens), list(a.track_tokens)
        )
        status = nd.EgoStatus(
            ego_pose=np.asarray(e.ego_pose),
            ego_velocity=np.asarray(e.ego_velocity),
            ego_acceleration=np.asarray(e.ego_acceleration),
            driving_command=np.asarray(e.driving_command),
            in_global_frame=bool(getattr(e, "in_global_frame", True)),
        )
        frames.append(
            nd.Frame(
                token=f.token,
                timestamp=f.timestamp,
                roadblock_ids=list(f.roadblock_ids),
                traffic_lights=list(f.traffic_lights),
                annotations=ann,
                ego_status=status,
                lidar=nd.Lidar(getattr(f.lidar, "lidar_pc", None)),
                cameras=f.cameras,
            )
        )
    return nd.Scene(scene_metadata=meta, map_api=navsim_scene.map_api, frames=frames)


def agent_input_from_navsim(agent_input: Any) -> Any:
    """A NAVSIM ``AgentInput`` for our agents: passthrough when NAVSIM's classes are ours, else copied."""
    from ..common import dataclasses as nd

    if isinstance(agent_input, nd.AgentInput):
        return agent_input
    return nd.AgentInput(list(agent_input.ego_statuses), list(agent_input.cameras), list(agent_input.lidars))


class MetricCacheDir:
    """Random access to a NAVSIM v1.1 metric-cache folder: ``tokens`` and ``load(token) -> MetricScene``
    (what the PDMS cache builder uses; each worker process opens its own)."""

    def __init__(self, cache_dir: str, navsim_root: Optional[str] = None, nuplan_root: Optional[str] = None):
        _ensure_navsim(navsim_root, nuplan_root)
        self.cache_dir = cache_dir
        self._paths = dict(metric_cache_paths(cache_dir))
        self.tokens = sorted(self._paths)

    def load(self, token: str) -> MetricScene:
        if token not in self._paths:
            raise KeyError(f"token {token!r} is not in the metric cache {self.cache_dir}")
        return load_metric_cache(self._paths[token])


def open_metric_cache_dir(cache_dir: str) -> MetricCacheDir:
    return MetricCacheDir(cache_dir)
