"""Write a tiny but real NAVSIM v1.1 dataset (OpenScene logs, sensor blobs, nuPlan map) from synthetic scenes.

The scenes come from the project's synthetic families (``navsim_drivedpo.synthetic``); everything is written in
the formats NAVSIM v1.1 and nuplan-devkit read, so that NAVSIM's own scripts (``run_metric_caching.py``,
``run_training.py``, ``run_pdm_score.py``, ``run_create_submission_pickle.py``) run on it unchanged:

* ``OUT/navsim_logs/<split>/<log>.pkl``: one log per scene, a list of 14 OpenScene frame dicts (4 history + 10
  future at 2 Hz) with the keys that ``navsim/common/dataclasses.py`` reads (``token``, ``timestamp``,
  ``log_name``, ``scene_token``, ``map_location``, ``roadblock_ids``, ``traffic_lights``,
  ``ego2global_translation`` / ``_rotation``, ``ego_dynamic_state``, ``driving_command``, ``anns``, ``cams``,
  ``lidar_path``) plus the usual OpenScene extras (``ego2global``, ``lidar2ego_*``, ``frame_idx``, ...).
* ``OUT/sensor_blobs/<split>/<log>/CAM_*/<token>.jpg`` (the rendered ``cam_l0`` / ``cam_f0`` / ``cam_r0``; the
  other five cameras a flat grey image) and ``MergedPointCloud/<token>.pcd`` (binary PCD with the fields
  ``x y z intensity ring lidar_info`` that nuPlan's ``LidarPointCloud.from_buffer(..., "pcd")`` parses), for the
  4 history frames (as NAVSIM's test splits ship them).
* ``OUT/maps/nuplan-maps-v1.0.json`` and ``OUT/maps/<location>/<version>/map.gpkg`` for the four nuPlan
  locations (``GPKGMapsDB`` opens all four): the scenes' roads, placed at their UTM-like coordinates, all in
  ``us-nv-las-vegas-strip`` (the other three hold the same file). Layers: ``lanes_polygons``,
  ``lane_groups_polygons``, ``lane_connectors``, ``lane_group_connectors``, ``baseline_paths``, ``boundaries``,
  ``gen_lane_connectors_scaled_width_polygons``, ``intersections``, ``carpark_areas``, ``road_segments``,
  ``generic_drivable_areas``, ``walkways``, ``crosswalks``, ``stop_polygons`` and ``meta``.
  Consecutive roadblock pieces of a synthetic road (50 m each, lanes end to end) are merged into one roadblock
  (nuPlan links roadblocks only through roadblock connectors); a lane's baseline path is the mid-line of its
  band polygon; lane / lane-connector links are found where one baseline ends at the next one's start.
* ``--navsim-root DIR`` (a NAVSIM checkout that is *a copy*, never the repository): adds the train/test split
  configs ``e2e_tiny_trainval`` / ``e2e_tiny_test`` (``config/common/train_test_split/``). Log names are taken
  from NAVSIM's own ``train_logs`` / ``val_logs`` lists, so ``run_training.py``'s log split applies unchanged.

``--navsim-version v2`` (NAVSIM v2.2, ``run_walkthrough_v2.sh``; the default ``v1.1`` writes exactly what it wrote
before): each frame's ``traffic_lights`` are the scene's ``(lane-connector fid, is_red)`` pairs (v2 scores TLC); the
sensors of frame 4 are rendered too; the split configs carry v2.2's ``SceneFilter`` fields (no synthetic scenes,
empty stage-two token lists), and ``e2e_tiny_test`` reads two adjacent 13-frame scenes (4 history + 9 future) per
log, so that ``run_pdm_score_one_stage.py`` finds previous frames (it fails without any) and scores EC.

Run with an interpreter that has numpy, shapely, geopandas, pyogrio, pillow and the project (not NAVSIM): see
``dev/navsim_e2e/README.md``.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import pickle
import shutil
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(HERE)))

MAP_VERSION = "nuplan-maps-v1.0"
# the map versions of nuPlan's four locations (nuplan-maps-v1.0.json)
LOCATIONS = {
    "sg-one-north": "9.17.1964",
    "us-ma-boston": "9.12.1817",
    "us-nv-las-vegas-strip": "9.15.1915",
    "us-pa-pittsburgh-hazelwood": "9.17.1937",
}
LOCATION = "us-nv-las-vegas-strip"
CRS = "EPSG:32611"  # UTM zone 11N (Las Vegas): the scenes' x ~ 3e5..7e5, y ~ 3.9e6..4.1e6 m
CAMS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
DEFAULT_FAMILIES = ("lead_braking", "overtake_oncoming", "narrow_curve", "multilane_lane_change", "intersection")
LINK_TOL = 0.05  # m: a baseline that ends within this of another's start leads into it


# ----------------------------------------------------------------------------------------------- scenes
def generate(family: str, seed: int, index: int):
    """(SceneRecord, LocalWorld, Placement) of the synthetic scene ``index`` of ``family`` (as generate_scene)."""
    import zlib

    from navsim_drivedpo.synthetic import generator as g

    rng = np.random.default_rng([seed, index, 1, zlib.crc32(family.encode())])
    token = g.scene_token(seed, index, family)
    for _ in range(g.MAX_REDRAWS):
        world = g.FAMILIES[family](rng)
        if world is None:
            continue
        probe = copy.deepcopy(rng)  # world_to_record draws the placement first
        place = g.Placement(
            float(probe.uniform(3e5, 7e5)), float(probe.uniform(3.9e6, 4.1e6)), float(probe.uniform(-np.pi, np.pi))
        )
        record = g.world_to_record(world, token, f"synthetic-{family}-s{seed}", rng, with_sensors=False)
        if g.human_scores_safe(record.metric):
            g.attach_sensors(record.scene, world, token)
            return record, world, place
    raise RuntimeError(f"{family}: no safe scene for seed {seed} index {index}")


# -------------------------------------------------------------------------------------------------- map
def _band_sides(ring: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(right, left) polylines of a band ring written as right side then left side reversed (roads.band)."""
    k = len(ring) // 2
    if len(ring) != 2 * k or k < 2:
        raise ValueError(f"not a band polygon ({len(ring)} points)")
    return ring[:k], ring[k:][::-1]


class MapBuilder:
    """Collects the scenes' map objects (global frame) and writes a nuPlan GPKG map."""

    def __init__(self) -> None:
        self._next = 1
        self.blocks: List[Dict] = []  # ROADBLOCK / ROADBLOCK_CONNECTOR
        self.edges: List[Dict] = []  # LANE / LANE_CONNECTOR
        self.areas: List[Dict] = []  # INTERSECTION / CARPARK_AREA / others

    def fid(self) -> int:
        self._next += 1
        return self._next - 1

    def add_scene(self, world, place, speed_limits: Optional[Dict[str, float]] = None) -> Dict[str, str]:
        """Adds one scene's objects; returns {synthetic roadblock id: map fid (str)}; the scene's lane connectors
        (never merged) are in ``self.last_connectors``: {synthetic lane-connector token: map fid (int)}.
        ``speed_limits`` ({lane / lane-connector token: m/s}, the scene's lane graph; a merged lane takes its first
        piece's): the map's ``speed_limit_mps``; without it lanes get 15 and connectors 10 m/s (as before)."""
        import shapely

        objs = [(o.token, o.layer, place.xy(np.asarray(o.exterior, float)), o.roadblock_id) for o in world.map_objects]
        blocks = {t: dict(token=t, layer=l, polys=[shapely.Polygon(x)]) for t, l, x, _ in objs if "ROADBLOCK" in l}
        edges = []
        for t, l, x, rb in objs:
            if l in ("LANE", "LANE_CONNECTOR"):
                right, left = _band_sides(x)
                if "_rbo" in rb:  # build_road's opposite lanes: bands along the path, driven against it
                    right, left = left[::-1], right[::-1]
                edges.append(dict(token=t, layer=l, block=rb, right=right, left=left, polys=[shapely.Polygon(x)]))
                if speed_limits is not None and t in speed_limits:
                    edges[-1]["speed_limit"] = float(speed_limits[t])
            elif "ROADBLOCK" not in l:
                self.areas.append(dict(layer=l, poly=shapely.Polygon(x), fid=self.fid()))
        # merge lane -> lane links across roadblock pieces (consecutive pieces of one road)
        parent = {t: t for t in blocks}

        def find(t):
            while parent[t] != t:
                t = parent[t]
            return t

        def mid(e):
            return 0.5 * (e["right"] + e["left"])

        changed = True
        while changed:
            changed = False
            for a in edges:
                for b in edges:
                    if a is b or a["layer"] != "LANE" or b["layer"] != "LANE" or a["block"] == b["block"]:
                        continue
                    if np.hypot(*(mid(a)[-1] - mid(b)[0])) < LINK_TOL:
                        a["right"] = np.concatenate([a["right"], b["right"][1:]])
                        a["left"] = np.concatenate([a["left"], b["left"][1:]])
                        a["polys"] += b["polys"]
                        ra, rb_ = find(a["block"]), find(b["block"])
                        if ra != rb_:
                            parent[rb_] = ra
                            blocks[ra]["polys"] += blocks[rb_]["polys"]
                        edges.remove(b)
                        changed = True
                        break
                if changed:
                    break
        ids: Dict[str, str] = {}
        for t, blk in blocks.items():
            root = find(t)
            if root == t:
                blk["fid"] = self.fid()
                self.blocks.append(blk)
        for t in blocks:
            ids[t] = str(blocks[find(t)]["fid"])
        self.last_connectors: Dict[str, int] = {}
        for e in edges:
            e["block_fid"] = int(ids[find(e["block"])]) if e["block"] in blocks else int(ids[e["block"]])
            e["fid"] = self.fid()
            e["baseline"] = mid(e)
            self.edges.append(e)
            if e["layer"] == "LANE_CONNECTOR":
                self.last_connectors[e["token"]] = e["fid"]
        # lane indices (0 = leftmost) per roadblock, from the lateral offset at the start
        for blk in self.blocks:
            lanes = [e for e in self.edges if e["block_fid"] == blk["fid"]]
            if not lanes:
                continue
            p0, p1 = lanes[0]["baseline"][0], lanes[0]["baseline"][1]
            normal = np.array([-(p1 - p0)[1], (p1 - p0)[0]])
            order = sorted(lanes, key=lambda e: -float(np.dot(e["baseline"][0] - p0, normal)))
            for i, e in enumerate(order):
                e["index"] = i
        return ids

    @staticmethod
    def _union(polys):
        import shapely

        u = shapely.union_all([p.buffer(0.01) for p in polys]).buffer(-0.01)
        if u.geom_type != "Polygon":
            u = max(getattr(u, "geoms", [u]), key=lambda g: g.area)
        return u

    def write(self, maps_root: str) -> None:
        import geopandas as gpd
        import pandas as pd
        import pyogrio
        import shapely

        lanes = [e for e in self.edges if e["layer"] == "LANE"]
        conns = [e for e in self.edges if e["layer"] == "LANE_CONNECTOR"]
        # links: a baseline ending at another's start leads into it
        nxt: Dict[int, List[int]] = {e["fid"]: [] for e in self.edges}
        prv: Dict[int, List[int]] = {e["fid"]: [] for e in self.edges}
        for a in self.edges:
            for b in self.edges:
                if a is not b and np.hypot(*(a["baseline"][-1] - b["baseline"][0])) < LINK_TOL:
                    nxt[a["fid"]].append(b["fid"])
                    prv[b["fid"]].append(a["fid"])
        block_of = {e["fid"]: e["block_fid"] for e in self.edges}
        far = shapely.box(0.0, 0.0, 2.0, 2.0)  # (0, 0) is far from every scene: placeholder rows
        boundaries, baselines = [], []

        def boundary(line) -> int:
            f = self.fid()
            boundaries.append(dict(fid=f, boundary_type_fid=2, geometry=shapely.LineString(line)))
            return f

        lane_rows, lc_rows, lcp_rows = [], [], []
        for e in lanes:
            lb, rb = boundary(e["left"]), boundary(e["right"])
            baselines.append(
                dict(
                    fid=self.fid(), lane_fid=e["fid"], lane_connector_fid=-1, geometry=shapely.LineString(e["baseline"])
                )
            )
            lane_rows.append(
                dict(
                    fid=e["fid"],
                    lane_fid=e["fid"],
                    lane_group_fid=e["block_fid"],
                    lane_index=e["index"],
                    speed_limit_mps=e.get("speed_limit", 15.0),
                    left_boundary_fid=lb,
                    right_boundary_fid=rb,
                    creator_id=0,
                    geometry=self._union(e["polys"]),
                )
            )
        for e in conns:
            lb, rb = boundary(e["left"]), boundary(e["right"])
            baselines.append(
                dict(
                    fid=self.fid(), lane_fid=-1, lane_connector_fid=e["fid"], geometry=shapely.LineString(e["baseline"])
                )
            )
            poly = self._union(e["polys"])
            src = prv[e["fid"]][:1] or [-1]
            dst = nxt[e["fid"]][:1] or [-1]
            lc_rows.append(
                dict(
                    fid=e["fid"],
                    lane_group_connector_fid=e["block_fid"],
                    exit_lane_fid=src[0],  # nuPlan: the lane this connector leaves (incoming edge)
                    entry_lane_fid=dst[0],  # the lane it enters (outgoing edge)
                    speed_limit_mps=e.get("speed_limit", 10.0),
                    traffic_light_stop_line_fids="",
                    geometry=poly,
                )
            )
            lcp_rows.append(
                dict(
                    fid=self.fid(),
                    lane_connector_fid=e["fid"],
                    left_boundary_fid=lb,
                    right_boundary_fid=rb,
                    geometry=poly,
                )
            )
        rb_rows, rbc_rows = [], []
        inter = [a for a in self.areas if a["layer"] == "INTERSECTION"]
        for blk in self.blocks:
            poly = self._union(blk["polys"])
            if blk["layer"] == "ROADBLOCK":
                rb_rows.append(dict(fid=blk["fid"], geometry=poly))
            else:
                members = [e for e in conns if e["block_fid"] == blk["fid"]]
                frm = [block_of[f] for e in members for f in prv[e["fid"]]][:1] or [-1]
                to = [block_of[f] for e in members for f in nxt[e["fid"]]][:1] or [-1]
                hit = [a["fid"] for a in inter if a["poly"].intersects(poly)][:1] or [-1]
                rbc_rows.append(
                    dict(
                        fid=blk["fid"],
                        from_lane_group_fid=frm[0],
                        to_lane_group_fid=to[0],
                        intersection_fid=hit[0],
                        geometry=poly,
                    )
                )

        def area_rows(layer):
            rows = [dict(fid=a["fid"], geometry=a["poly"]) for a in self.areas if a["layer"] == layer]
            return rows or [dict(fid=self.fid(), geometry=far)]

        road_segments = [dict(fid=self.fid(), geometry=r["geometry"]) for r in rb_rows]
        layers = {
            "lanes_polygons": lane_rows,
            "lane_groups_polygons": rb_rows,
            "lane_connectors": lc_rows,
            "lane_group_connectors": rbc_rows,
            "gen_lane_connectors_scaled_width_polygons": lcp_rows,
            "baseline_paths": baselines,
            "boundaries": boundaries,
            "intersections": area_rows("INTERSECTION"),
            "carpark_areas": area_rows("CARPARK_AREA"),
            "walkways": area_rows("WALKWAYS"),
            "crosswalks": area_rows("CROSSWALK"),
            "generic_drivable_areas": area_rows("GENERIC_DRIVABLE_AREA"),
            "road_segments": road_segments,
            "stop_polygons": [dict(fid=self.fid(), stop_polygon_type_fid=0, geometry=far)],
        }
        for name in ("lane_connectors", "lane_group_connectors", "gen_lane_connectors_scaled_width_polygons"):
            if not layers[name]:
                raise ValueError(f"map: layer {name} would be empty (add a family with an intersection)")
        os.makedirs(maps_root, exist_ok=True)
        first = None
        for loc, version in LOCATIONS.items():
            d = os.path.join(maps_root, loc, version)
            os.makedirs(d, exist_ok=True)
            path = os.path.join(d, "map.gpkg")
            if os.path.exists(path):
                os.remove(path)
            if first is not None:
                shutil.copyfile(first, path)
                continue
            for name, rows in layers.items():
                df = pd.DataFrame(rows).set_index("fid")
                gdf = gpd.GeoDataFrame(df, geometry="geometry", crs=CRS)
                gdf.to_file(path, layer=name, driver="GPKG", engine="pyogrio", index=True)
            meta = pd.DataFrame({"key": ["projectedCoordSystem", "version"], "value": [CRS, version]})
            pyogrio.write_dataframe(meta, path, layer="meta", driver="GPKG")
            first = path
        metadata = {loc: {"version": v, "layers": {}} for loc, v in LOCATIONS.items()}
        with open(os.path.join(maps_root, MAP_VERSION + ".json"), "w") as fh:
            json.dump(metadata, fh, indent=1)


# ------------------------------------------------------------------------------------------------- logs
def _quat_wxyz(yaw: float) -> List[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def write_pcd(path: str, pc: np.ndarray) -> None:
    """Binary PCD with x y z intensity ring lidar_info (float32), from a NAVSIM (6, N) array."""
    pc = np.asarray(pc, np.float32).reshape(6, -1)
    n = pc.shape[1]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity ring lidar_info\n"
        "SIZE 4 4 4 4 4 4\nTYPE F F F F F F\nCOUNT 1 1 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    with open(path, "wb") as fh:
        fh.write(header.encode())
        fh.write(np.ascontiguousarray(pc.T).tobytes())


def scene_to_log(
    record,
    rb_ids: Dict[str, str],
    log_name: str,
    split: str,
    out: str,
    grey: Dict[Tuple[int, int], bytes],
    connector_ids: Optional[Dict[str, int]] = None,
) -> List[Dict]:
    """The OpenScene frame dicts of one scene; writes its sensor blobs under OUT/sensor_blobs/<split>/<log>/.

    ``connector_ids`` ({synthetic lane-connector token: map fid}, NAVSIM v2): each frame's ``traffic_lights`` are
    the scene's own ``(lane_connector_id, is_red)`` pairs (OpenScene's int ids); without it the list is empty
    (NAVSIM v1.1 does not score traffic lights)."""
    from io import BytesIO

    from PIL import Image

    scene = record.scene
    blob_dir = os.path.join(out, "sensor_blobs", split, log_name)
    for c in CAMS + ("MergedPointCloud",):
        os.makedirs(os.path.join(blob_dir, c), exist_ok=True)
    frames = []
    scene_token = scene.scene_metadata.scene_token
    n = len(scene.frames)
    for k, fr in enumerate(scene.frames):
        st = fr.ego_status
        pose = np.asarray(st.ego_pose, np.float64)
        translation = [float(pose[0]), float(pose[1]), 0.0]
        rotation = _quat_wxyz(float(pose[2]))
        e2g = np.eye(4)
        c, s = np.cos(pose[2]), np.sin(pose[2])
        e2g[:2, :2] = [[c, -s], [s, c]]
        e2g[:2, 3] = pose[:2]
        ann = fr.annotations
        cams: Dict[str, Dict] = {}
        has_sensors = fr.lidar is not None and getattr(fr.lidar, "lidar_pc", None) is not None
        for cam in CAMS:
            rel = f"{log_name}/{cam}/{fr.token}.jpg"
            c_obj = getattr(fr.cameras, cam.lower(), None)
            img = getattr(c_obj, "image", None)
            if has_sensors:
                if img is not None:
                    buf = BytesIO()
                    Image.fromarray(np.asarray(img, np.uint8)).save(buf, format="JPEG", quality=90)
                    data = buf.getvalue()
                else:
                    data = grey.setdefault((270, 480), _grey_jpeg(270, 480))
                with open(os.path.join(out, "sensor_blobs", split, rel), "wb") as fh:
                    fh.write(data)
            cams[cam] = dict(
                data_path=rel,
                sensor2lidar_rotation=_field(c_obj, "sensor2lidar_rotation", np.eye(3)),
                sensor2lidar_translation=_field(c_obj, "sensor2lidar_translation", np.zeros(3)),
                cam_intrinsic=_field(c_obj, "intrinsics", [[400.0, 0, 240.0], [0, 400.0, 135.0], [0, 0, 1]]),
                distortion=np.zeros(5, np.float64),
            )
        lidar_rel = f"{log_name}/MergedPointCloud/{fr.token}.pcd"
        if has_sensors:
            write_pcd(os.path.join(out, "sensor_blobs", split, lidar_rel), fr.lidar.lidar_pc)
        frames.append(
            dict(
                token=fr.token,
                frame_idx=k,
                timestamp=int(fr.timestamp),
                log_name=log_name,
                log_token=hashlib.sha1(log_name.encode()).hexdigest()[:16],
                scene_name=f"{log_name}-{scene_token}",
                scene_token=scene_token,
                map_location=LOCATION,
                roadblock_ids=list(dict.fromkeys(rb_ids[r] for r in fr.roadblock_ids)),
                vehicle_name="pacifica",
                can_bus=np.zeros(18, np.float64),
                lidar_path=lidar_rel,
                lidar2ego_translation=[1.5, 0.0, 1.8],
                lidar2ego_rotation=[1.0, 0.0, 0.0, 0.0],
                ego2global_translation=translation,
                ego2global_rotation=rotation,
                ego2global=e2g,
                lidar2ego=np.eye(4),
                lidar2global=e2g,
                ego_dynamic_state=[
                    float(st.ego_velocity[0]),
                    float(st.ego_velocity[1]),
                    float(st.ego_acceleration[0]),
                    float(st.ego_acceleration[1]),
                ],
                driving_command=np.asarray(st.driving_command, np.int64),
                traffic_lights=_traffic_lights(fr, connector_ids),
                sample_prev=scene.frames[k - 1].token if k > 0 else None,
                sample_next=scene.frames[k + 1].token if k + 1 < n else None,
                cams=cams,
                anns=dict(
                    gt_boxes=np.asarray(ann.boxes, np.float64).reshape(-1, 7),
                    gt_names=[str(x) for x in ann.names],
                    gt_velocity_3d=np.asarray(ann.velocity_3d, np.float64).reshape(-1, 3),
                    instance_tokens=list(ann.instance_tokens),
                    track_tokens=list(ann.track_tokens),
                ),
            )
        )
    return frames


def _traffic_lights(frame, connector_ids: Optional[Dict[str, int]]) -> List[Tuple[int, bool]]:
    """OpenScene's ``traffic_lights`` of a frame: [] for v1.1, else (map lane-connector fid, is_red) pairs."""
    if connector_ids is None:
        return []  # not scored in NAVSIM v1.1
    out = []
    for token, red in frame.traffic_lights:
        if token not in connector_ids:
            raise ValueError(f"traffic light on {token!r}: not a lane connector of the scene's map")
        out.append((int(connector_ids[token]), bool(red)))
    return out


def render_fifth_frame(scene, world) -> None:
    """Renders the sensors of frame 4 (t = +0.5 s) too, the current frame of a log's second 13-frame scene (v2's
    test split). The first four frames keep their sensors (``history_sensors`` seeds each frame by its position)."""
    from navsim_drivedpo.common import dataclasses as nd
    from navsim_drivedpo.synthetic.render import history_sensors
    from navsim_drivedpo.synthetic.world import FRAME_IDX

    pc, cams = history_sensors(world, scene.scene_metadata.initial_token, FRAME_IDX[:5])[4]
    scene.frames[4].lidar = nd.Lidar(pc)
    scene.frames[4].cameras = nd.Cameras(**cams)


def _field(camera, name: str, default) -> np.ndarray:
    """A camera's calibration array, or ``default`` for a camera the renderer does not draw."""
    value = getattr(camera, name, None)
    return np.asarray(default if value is None else value, np.float64)


def _grey_jpeg(h: int, w: int) -> bytes:
    from io import BytesIO

    from PIL import Image

    buf = BytesIO()
    Image.fromarray(np.full((h, w, 3), 128, np.uint8)).save(buf, format="JPEG")
    return buf.getvalue()


def navsim_log_names(navsim_root: str, key: str, n: int) -> List[str]:
    """The first ``n`` log names of NAVSIM's ``train_logs`` / ``val_logs`` / ``test_logs`` lists."""
    path = os.path.join(navsim_root, "navsim/planning/script/config/training/default_train_val_test_log_split.yaml")
    out, inside = [], False
    with open(path) as fh:
        for line in fh:
            if not line.startswith(" "):
                inside = line.strip() == f"{key}:"
                continue
            if inside and line.strip().startswith("- "):
                out.append(line.strip()[2:].strip().strip("'\""))
                if len(out) == n:
                    break
    if len(out) < n:
        raise ValueError(f"{path}: fewer than {n} {key}")
    return out


SPLIT_YAML = """# tiny synthetic split written by dev/navsim_e2e/make_dataset.py (drivedpo); every scene of every log
defaults:
  - scene_filter: {scene_filter}

data_split: {data_split}
"""
FILTER_YAML = """# dev/navsim_e2e/make_dataset.py: all 14-frame scenes (4 history + 10 future) of every log
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: 4
num_future_frames: 10
frame_interval: 1
has_route: true

max_scenes: null
log_names: null
tokens: null
"""


# NAVSIM v2.2's SceneFilter: no synthetic scenes (a one-stage split, as navtest); the stage-two token lists are
# empty lists, not null: run_create_submission_pickle.py iterates SceneLoader.reactive_tokens_stage_two, which is
# None (a TypeError) when reactive_synthetic_initial_tokens is null
FILTER_YAML_V2 = (
    FILTER_YAML.replace("make_dataset.py:", "make_dataset.py --navsim-version v2:")
    + """include_synthetic_scenes: false
synthetic_scene_tokens: null
reactive_synthetic_initial_tokens: []
non_reactive_synthetic_initial_tokens: []
"""
)


# NAVSIM v2.2's run_pdm_score_one_stage.py needs at least one pair of adjacent scenes (start times 0.5 s apart in
# one log) in the split: with none, create_scene_aggregators ends in pd.concat([]) (ValueError "No objects to
# concatenate"). navtest has thousands; a 14-frame log has two 13-frame scenes (4 history + 9 future, 4.5 s: more
# than the 4 s that metric caching and scoring read, as navhard_two_stage's 4 + 8), so the second one gets NAVSIM's
# two-frame extended comfort (EC) against the first
FILTER_YAML_V2_ADJACENT = FILTER_YAML_V2.replace(
    "all 14-frame scenes (4 history + 10 future)", "every 13-frame scene (4 history + 9 future, 2 per log)"
).replace("num_future_frames: 10", "num_future_frames: 9")


def write_split_configs(navsim_root: str, navsim_version: str = "v1.1") -> List[str]:
    d = os.path.join(navsim_root, "navsim/planning/script/config/common/train_test_split")
    if os.path.isdir(os.path.join(navsim_root, ".git")):
        raise ValueError(f"{navsim_root}: a git checkout; give a copy (e.g. a `git archive` extract)")
    trainval = SPLIT_YAML.format(data_split="e2e_tiny_trainval", scene_filter="e2e_tiny")
    if navsim_version == "v1.1":
        files = {
            os.path.join(d, "e2e_tiny_trainval.yaml"): trainval,
            os.path.join(d, "e2e_tiny_test.yaml"): SPLIT_YAML.format(
                data_split="e2e_tiny_test", scene_filter="e2e_tiny"
            ),
            os.path.join(d, "scene_filter", "e2e_tiny.yaml"): FILTER_YAML,
        }
    else:  # the test split: two adjacent scenes per log (frames 0-12 and 1-13, 4 history + 9 future)
        test = SPLIT_YAML.format(data_split="e2e_tiny_test", scene_filter="e2e_tiny_adjacent")
        files = {
            os.path.join(d, "e2e_tiny_trainval.yaml"): trainval,
            os.path.join(d, "e2e_tiny_test.yaml"): test,
            os.path.join(d, "scene_filter", "e2e_tiny.yaml"): FILTER_YAML_V2,
            os.path.join(d, "scene_filter", "e2e_tiny_adjacent.yaml"): FILTER_YAML_V2_ADJACENT,
        }
    for p, text in files.items():
        with open(p, "w") as fh:
            fh.write(text)
    return list(files)


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="dataset root (OPENSCENE_DATA_ROOT; maps in OUT/maps)")
    ap.add_argument("--navsim-root", required=True, help="a COPY of NAVSIM v1.1 (log names; split configs added)")
    ap.add_argument("--families", nargs="+", default=list(DEFAULT_FAMILIES))
    ap.add_argument("--train", type=int, default=1, help="train scenes per family")
    ap.add_argument("--val", type=int, default=1, help="val scenes (NAVSIM val_logs) in all, spread over families")
    ap.add_argument("--test", type=int, default=1, help="test scenes per family")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-split-configs", action="store_true", help="do not add the split YAMLs to --navsim-root")
    ap.add_argument(
        "--navsim-version",
        choices=("v1.1", "v2"),
        default="v1.1",
        help="v2: NAVSIM v2.2's split configs (SceneFilter's synthetic-scene fields) and the scenes' traffic lights "
        "in the logs (TLC is scored); v1.1 (default): as before",
    )
    args = ap.parse_args(argv)

    out = os.path.abspath(args.out)
    for sub in ("navsim_logs", "sensor_blobs", "maps"):
        shutil.rmtree(os.path.join(out, sub), ignore_errors=True)
    fams = list(args.families)
    plan = []  # (split, family, index, kind)
    idx = 0
    for f in fams:
        for _ in range(args.train):
            plan.append(("e2e_tiny_trainval", f, idx, "train_logs"))
            idx += 1
    for j in range(args.val):
        plan.append(("e2e_tiny_trainval", fams[j % len(fams)], idx, "val_logs"))
        idx += 1
    for f in fams:
        for _ in range(args.test):
            plan.append(("e2e_tiny_test", f, idx, "test_logs"))
            idx += 1
    names = {k: iter(navsim_log_names(args.navsim_root, k, sum(p[3] == k for p in plan))) for k in {p[3] for p in plan}}
    mb = MapBuilder()
    grey: Dict = {}
    manifest = []
    for split, fam, i, kind in plan:
        record, world, place = generate(fam, args.seed, i)
        rb_ids = mb.add_scene(world, place)
        log_name = next(names[kind])
        lights = None
        if args.navsim_version == "v2":
            lights = mb.last_connectors
            render_fifth_frame(record.scene, world)  # the current frame of the log's second (adjacent) scene
        frames = scene_to_log(record, rb_ids, log_name, split, out, grey, lights)
        d = os.path.join(out, "navsim_logs", split)
        os.makedirs(d, exist_ok=True)
        with open(os.path.join(d, log_name + ".pkl"), "wb") as fh:
            pickle.dump(frames, fh)
        manifest.append(dict(split=split, family=fam, index=i, log=log_name, kind=kind, token=frames[3]["token"]))
        print(f"{split:18s} {kind:10s} {fam:22s} {log_name}  token {frames[3]['token']}", flush=True)
    mb.write(os.path.join(out, "maps"))
    with open(os.path.join(out, "manifest.json"), "w") as fh:
        json.dump(
            dict(seed=args.seed, families=fams, navsim_version=args.navsim_version, scenes=manifest), fh, indent=1
        )
    for p in [] if args.no_split_configs else write_split_configs(args.navsim_root, args.navsim_version):
        print("split config:", p)
    print(f"wrote {len(manifest)} scenes, map {os.path.join(out, 'maps')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
