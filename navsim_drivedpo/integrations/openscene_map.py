"""nuPlan GPKG maps of synthetic worlds, for a NAVSIM-format dataset (``drivedpo scenes export-navsim``).

:class:`MapBuilder` collects the map objects of several scenes, each placed in the global frame (metres, UTM-like
coordinates), and writes ``MAPS/nuplan-maps-v1.0.json`` and ``MAPS/<location>/<version>/map.gpkg`` for the four
nuPlan locations (nuplan-devkit's ``GPKGMapsDB`` opens all four): the scenes' roads sit in
``us-nv-las-vegas-strip``, the other three hold a copy of the same file. Layers: ``lanes_polygons``,
``lane_groups_polygons``, ``lane_connectors``, ``lane_group_connectors``, ``baseline_paths``, ``boundaries``,
``gen_lane_connectors_scaled_width_polygons``, ``intersections``, ``carpark_areas``, ``road_segments``,
``generic_drivable_areas``, ``walkways``, ``crosswalks``, ``stop_polygons`` and ``meta``.

Why the merging: a synthetic road is cut into 50 m roadblock pieces with lanes end to end, but nuPlan links
roadblocks only through roadblock connectors, so consecutive pieces of one road become one roadblock and their
lanes one lane. A lane's baseline path is the mid-line of its band polygon; lane / lane-connector links are found
where one baseline ends within :data:`LINK_TOL` of the next one's start. Map feature ids (``fid``) are handed out
in one running sequence, in a fixed order, so the same scenes always give the same file.

The map objects are read duck-typed (``world.map_objects``: ``token``, ``layer``, ``exterior`` (K, 2) local
metres, ``roadblock_id``; ``place.xy``: local -> global); geopandas, pyogrio and shapely are imported only when a
map is built or written.
"""

from __future__ import annotations

import json
import os
import shutil
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..common.atomic import atomic_write_text

MAP_VERSION = "nuplan-maps-v1.0"
#: the map versions of nuPlan's four locations (nuplan-maps-v1.0.json)
LOCATIONS = {
    "sg-one-north": "9.17.1964",
    "us-ma-boston": "9.12.1817",
    "us-nv-las-vegas-strip": "9.15.1915",
    "us-pa-pittsburgh-hazelwood": "9.17.1937",
}
#: the location every scene is placed in
LOCATION = "us-nv-las-vegas-strip"
CRS = "EPSG:32611"  # UTM zone 11N (Las Vegas): the scenes' x ~ 3e5..7e5, y ~ 3.9e6..4.1e6 m
LINK_TOL = 0.05  # m: a baseline that ends within this of another's start leads into it
#: ``gpkg_contents.last_change`` of every layer: GDAL writes the current time there unless ``OGR_CURRENT_DATE`` is
#: set; a fixed value makes the same scenes give the same file, byte for byte
MAP_TIMESTAMP = "2000-01-01T00:00:00.000Z"
#: speed limits [m/s] of lanes / lane connectors without one from the scene's lane graph
DEFAULT_LANE_SPEED_MPS, DEFAULT_CONNECTOR_SPEED_MPS = 15.0, 10.0


def _band_sides(ring: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(right, left) polylines of a band ring written as right side then left side reversed (roads.band)."""
    k = len(ring) // 2
    if len(ring) != 2 * k or k < 2:
        raise ValueError(f"not a band polygon ({len(ring)} points)")
    return ring[:k], ring[k:][::-1]


def _mid(e: Dict[str, Any]) -> np.ndarray:
    """The mid-line (K, 2) of a lane band: its baseline path."""
    return 0.5 * (e["right"] + e["left"])


def _union(polys):
    """One polygon of touching pieces (the largest part where they do not touch)."""
    import shapely

    u = shapely.union_all([p.buffer(0.01) for p in polys]).buffer(-0.01)
    if u.geom_type != "Polygon":
        u = max(getattr(u, "geoms", [u]), key=lambda g: g.area)
    return u


class _Blocks:
    """Union-find over one scene's roadblock tokens (merged pieces of one road share a root)."""

    def __init__(self, tokens) -> None:
        self.parent = {t: t for t in tokens}

    def find(self, t: str) -> str:
        while self.parent[t] != t:
            t = self.parent[t]
        return t


def _merge_pieces(edges: List[Dict], blocks: Dict[str, Dict], sets: _Blocks) -> None:
    """Merge lane -> lane links across roadblock pieces (consecutive pieces of one road) in place: the second
    lane is appended to the first and removed, and its roadblock joins the first's."""
    changed = True
    while changed:
        changed = False
        for a in edges:
            for b in edges:
                if a is b or a["layer"] != "LANE" or b["layer"] != "LANE" or a["block"] == b["block"]:
                    continue
                if np.hypot(*(_mid(a)[-1] - _mid(b)[0])) < LINK_TOL:
                    a["right"] = np.concatenate([a["right"], b["right"][1:]])
                    a["left"] = np.concatenate([a["left"], b["left"][1:]])
                    a["polys"] += b["polys"]
                    ra, rb_ = sets.find(a["block"]), sets.find(b["block"])
                    if ra != rb_:
                        sets.parent[rb_] = ra
                        blocks[ra]["polys"] += blocks[rb_]["polys"]
                    edges.remove(b)
                    changed = True
                    break
            if changed:
                break


class MapBuilder:
    """Collects the scenes' map objects (global frame) and writes a nuPlan GPKG map."""

    def __init__(self) -> None:
        self._next = 1
        self.blocks: List[Dict] = []  # ROADBLOCK / ROADBLOCK_CONNECTOR
        self.edges: List[Dict] = []  # LANE / LANE_CONNECTOR
        self.areas: List[Dict] = []  # INTERSECTION / CARPARK_AREA / others
        #: the last scene's lane connectors (never merged): {synthetic lane-connector token: map fid}
        self.last_connectors: Dict[str, int] = {}

    def fid(self) -> int:
        """The next map feature id (one sequence over every layer)."""
        self._next += 1
        return self._next - 1

    def add_scene(self, world, place, speed_limits: Optional[Dict[str, float]] = None) -> Dict[str, str]:
        """Adds one scene's objects; returns {synthetic roadblock id: map fid (str)}; the scene's lane connectors
        are in :attr:`last_connectors`. ``speed_limits`` ({lane / lane-connector token: m/s}, the scene's lane
        graph; a merged lane takes its first piece's): the map's ``speed_limit_mps``; without it lanes get
        :data:`DEFAULT_LANE_SPEED_MPS` and connectors :data:`DEFAULT_CONNECTOR_SPEED_MPS`."""
        blocks, edges = self._scene_objects(world, place, speed_limits)
        sets = _Blocks(blocks)
        _merge_pieces(edges, blocks, sets)
        ids: Dict[str, str] = {}
        for t, blk in blocks.items():
            if sets.find(t) == t:
                blk["fid"] = self.fid()
                self.blocks.append(blk)
        for t in blocks:
            ids[t] = str(blocks[sets.find(t)]["fid"])
        self.last_connectors = {}
        for e in edges:
            e["block_fid"] = int(ids[sets.find(e["block"])]) if e["block"] in blocks else int(ids[e["block"]])
            e["fid"] = self.fid()
            e["baseline"] = _mid(e)
            self.edges.append(e)
            if e["layer"] == "LANE_CONNECTOR":
                self.last_connectors[e["token"]] = e["fid"]
        self._index_lanes()
        return ids

    def _scene_objects(self, world, place, speed_limits) -> Tuple[Dict[str, Dict], List[Dict]]:
        """({roadblock token: block}, [lane / lane connector]) of one scene in the global frame; its other areas
        are added to :attr:`areas` (with their fids) on the way."""
        import shapely

        objs = [(o.token, o.layer, place.xy(np.asarray(o.exterior, float)), o.roadblock_id) for o in world.map_objects]
        blocks = {t: dict(token=t, layer=l, polys=[shapely.Polygon(x)]) for t, l, x, _ in objs if "ROADBLOCK" in l}
        edges = []
        for t, l, x, rb in objs:
            if l in ("LANE", "LANE_CONNECTOR"):
                right, left = _band_sides(x)
                if "_rbo" in rb:  # the road's opposite lanes: bands along the path, driven against it
                    right, left = left[::-1], right[::-1]
                edges.append(dict(token=t, layer=l, block=rb, right=right, left=left, polys=[shapely.Polygon(x)]))
                if speed_limits is not None and t in speed_limits:
                    edges[-1]["speed_limit"] = float(speed_limits[t])
            elif "ROADBLOCK" not in l:
                self.areas.append(dict(layer=l, poly=shapely.Polygon(x), fid=self.fid()))
        return blocks, edges

    def _index_lanes(self) -> None:
        """Lane indices (0 = leftmost) per roadblock, from the lateral offset at the start."""
        for blk in self.blocks:
            lanes = [e for e in self.edges if e["block_fid"] == blk["fid"]]
            if not lanes:
                continue
            p0, p1 = lanes[0]["baseline"][0], lanes[0]["baseline"][1]
            normal = np.array([-(p1 - p0)[1], (p1 - p0)[0]])
            order = sorted(lanes, key=lambda e: -float(np.dot(e["baseline"][0] - p0, normal)))
            for i, e in enumerate(order):
                e["index"] = i

    def write(self, maps_root: str) -> None:
        """Write ``maps_root/nuplan-maps-v1.0.json`` and the GPKG of every location (the same file in each)."""
        layers = _MapLayers(self).rows()
        os.makedirs(maps_root, exist_ok=True)
        first = None
        for loc, version in LOCATIONS.items():
            d = os.path.join(maps_root, loc, version)
            os.makedirs(d, exist_ok=True)
            path = os.path.join(d, "map.gpkg")
            if os.path.exists(path):
                os.remove(path)
            if first is None:
                _write_gpkg(path, layers, version)
                first = path
            else:
                shutil.copyfile(first, path)
        metadata = {loc: {"version": v, "layers": {}} for loc, v in LOCATIONS.items()}
        atomic_write_text(os.path.join(maps_root, MAP_VERSION + ".json"), json.dumps(metadata, indent=1))


def _write_gpkg(path: str, layers: Dict[str, List[Dict]], version: str) -> None:
    """One GPKG with every layer of ``layers`` ({name: rows with ``fid`` and ``geometry``}) and ``meta``, written
    beside ``path`` and moved onto it when complete."""
    import geopandas as gpd
    import pandas as pd
    import pyogrio

    tmp = os.path.join(os.path.dirname(path), ".tmp-" + os.path.basename(path))
    if os.path.exists(tmp):
        os.remove(tmp)
    before = pyogrio.get_gdal_config_option("OGR_CURRENT_DATE")
    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": MAP_TIMESTAMP})
    try:
        for name, rows in layers.items():
            df = pd.DataFrame(rows).set_index("fid")
            gdf = gpd.GeoDataFrame(df, geometry="geometry", crs=CRS)
            gdf.to_file(tmp, layer=name, driver="GPKG", engine="pyogrio", index=True)
        meta = pd.DataFrame({"key": ["projectedCoordSystem", "version"], "value": [CRS, version]})
        pyogrio.write_dataframe(meta, tmp, layer="meta", driver="GPKG")
    finally:
        pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": before})  # GDAL's setting is process-wide
    os.replace(tmp, path)


class _MapLayers:
    """The GPKG rows of a :class:`MapBuilder`'s objects; boundaries, baselines and placeholder rows take new
    fids from the builder in a fixed order (lanes, connectors, road segments, areas, stop polygons)."""

    def __init__(self, mb: MapBuilder) -> None:
        import shapely

        self.mb = mb
        self.lanes = [e for e in mb.edges if e["layer"] == "LANE"]
        self.conns = [e for e in mb.edges if e["layer"] == "LANE_CONNECTOR"]
        # links: a baseline ending at another's start leads into it
        self.nxt: Dict[int, List[int]] = {e["fid"]: [] for e in mb.edges}
        self.prv: Dict[int, List[int]] = {e["fid"]: [] for e in mb.edges}
        for a in mb.edges:
            for b in mb.edges:
                if a is not b and np.hypot(*(a["baseline"][-1] - b["baseline"][0])) < LINK_TOL:
                    self.nxt[a["fid"]].append(b["fid"])
                    self.prv[b["fid"]].append(a["fid"])
        self.block_of = {e["fid"]: e["block_fid"] for e in mb.edges}
        self.far = shapely.box(0.0, 0.0, 2.0, 2.0)  # (0, 0) is far from every scene: placeholder rows
        self.boundaries: List[Dict] = []
        self.baselines: List[Dict] = []

    def _boundary(self, line) -> int:
        import shapely

        f = self.mb.fid()
        self.boundaries.append(dict(fid=f, boundary_type_fid=2, geometry=shapely.LineString(line)))
        return f

    def _baseline(self, e: Dict, lane: bool) -> None:
        import shapely

        lane_fid, conn_fid = (e["fid"], -1) if lane else (-1, e["fid"])
        self.baselines.append(
            dict(
                fid=self.mb.fid(),
                lane_fid=lane_fid,
                lane_connector_fid=conn_fid,
                geometry=shapely.LineString(e["baseline"]),
            )
        )

    def lane_rows(self) -> List[Dict]:
        rows = []
        for e in self.lanes:
            lb, rb = self._boundary(e["left"]), self._boundary(e["right"])
            self._baseline(e, lane=True)
            rows.append(
                dict(
                    fid=e["fid"],
                    lane_fid=e["fid"],
                    lane_group_fid=e["block_fid"],
                    lane_index=e["index"],
                    speed_limit_mps=e.get("speed_limit", DEFAULT_LANE_SPEED_MPS),
                    left_boundary_fid=lb,
                    right_boundary_fid=rb,
                    creator_id=0,
                    geometry=_union(e["polys"]),
                )
            )
        return rows

    def connector_rows(self) -> Tuple[List[Dict], List[Dict]]:
        """(lane_connectors, gen_lane_connectors_scaled_width_polygons) rows."""
        lc_rows, lcp_rows = [], []
        for e in self.conns:
            lb, rb = self._boundary(e["left"]), self._boundary(e["right"])
            self._baseline(e, lane=False)
            poly = _union(e["polys"])
            src = self.prv[e["fid"]][:1] or [-1]
            dst = self.nxt[e["fid"]][:1] or [-1]
            lc_rows.append(
                dict(
                    fid=e["fid"],
                    lane_group_connector_fid=e["block_fid"],
                    exit_lane_fid=src[0],  # nuPlan: the lane this connector leaves (incoming edge)
                    entry_lane_fid=dst[0],  # the lane it enters (outgoing edge)
                    speed_limit_mps=e.get("speed_limit", DEFAULT_CONNECTOR_SPEED_MPS),
                    traffic_light_stop_line_fids="",
                    geometry=poly,
                )
            )
            lcp_rows.append(
                dict(
                    fid=self.mb.fid(),
                    lane_connector_fid=e["fid"],
                    left_boundary_fid=lb,
                    right_boundary_fid=rb,
                    geometry=poly,
                )
            )
        return lc_rows, lcp_rows

    def block_rows(self) -> Tuple[List[Dict], List[Dict]]:
        """(lane_groups_polygons, lane_group_connectors) rows."""
        rb_rows, rbc_rows = [], []
        inter = [a for a in self.mb.areas if a["layer"] == "INTERSECTION"]
        for blk in self.mb.blocks:
            poly = _union(blk["polys"])
            if blk["layer"] == "ROADBLOCK":
                rb_rows.append(dict(fid=blk["fid"], geometry=poly))
                continue
            members = [e for e in self.conns if e["block_fid"] == blk["fid"]]
            frm = [self.block_of[f] for e in members for f in self.prv[e["fid"]]][:1] or [-1]
            to = [self.block_of[f] for e in members for f in self.nxt[e["fid"]]][:1] or [-1]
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
        return rb_rows, rbc_rows

    def area_rows(self, layer: str) -> List[Dict]:
        """The areas of ``layer``, or one placeholder row far from every scene (nuPlan reads every layer)."""
        rows = [dict(fid=a["fid"], geometry=a["poly"]) for a in self.mb.areas if a["layer"] == layer]
        return rows or [dict(fid=self.mb.fid(), geometry=self.far)]

    def rows(self) -> Dict[str, List[Dict]]:
        """{GPKG layer name: rows}, in the order the layers are written."""
        lane_rows = self.lane_rows()
        lc_rows, lcp_rows = self.connector_rows()
        rb_rows, rbc_rows = self.block_rows()
        road_segments = [dict(fid=self.mb.fid(), geometry=r["geometry"]) for r in rb_rows]
        layers = {
            "lanes_polygons": lane_rows,
            "lane_groups_polygons": rb_rows,
            "lane_connectors": lc_rows,
            "lane_group_connectors": rbc_rows,
            "gen_lane_connectors_scaled_width_polygons": lcp_rows,
            "baseline_paths": self.baselines,
            "boundaries": self.boundaries,
            "intersections": self.area_rows("INTERSECTION"),
            "carpark_areas": self.area_rows("CARPARK_AREA"),
            "walkways": self.area_rows("WALKWAYS"),
            "crosswalks": self.area_rows("CROSSWALK"),
            "generic_drivable_areas": self.area_rows("GENERIC_DRIVABLE_AREA"),
            "road_segments": road_segments,
            "stop_polygons": [dict(fid=self.mb.fid(), stop_polygon_type_fid=0, geometry=self.far)],
        }
        for name in ("lane_connectors", "lane_group_connectors", "gen_lane_connectors_scaled_width_polygons"):
            if not layers[name]:
                raise ValueError(f"map: layer {name} would be empty (add a family with an intersection)")
        return layers
