"""Pinhole camera renderer and ground map of the synthetic suite (numpy only, deterministic).

Frames and units
----------------
* **LiDAR frame** = the frame's ego rear-axle frame: x forward, y left, z up, metres, z = 0 on the ground
  (``sensors.py``). Camera extrinsics are NAVSIM's ``sensor2lidar_rotation`` R (3x3) and
  ``sensor2lidar_translation`` t (3,): a point p_cam in the camera frame is ``R @ p_cam + t`` in the LiDAR frame.
* **Camera frame** (OpenCV): x right, y down, z forward (optical axis).
* **Pixels**: u = fx * X / Z + cx (column), v = fy * Y / Z + cy (row); pixel (row r, col c) covers
  u in [c, c + 1), v in [r, r + 1) and is sampled at its centre (c + 0.5, r + 0.5).
* **Local frame**: the LocalWorld frame (ego rear axle at the origin with heading 0 at t = 0).

Cameras (NAVSIM/OpenScene-like; values chosen here, stated exactly)
------------------------------------------------------------------
Originals are 1920 x 1080 with fx = fy = 1545 px, cx = 960, cy = 540 (horizontal FOV 63.7 deg).  Images are
**stored at 480 x 270** (scale 1/4): ``intrinsics`` = [[386.25, 0, 240], [0, 386.25, 135], [0, 0, 1]].
The agent's ``CameraFeatureBuilder`` scales NAVSIM's Transfuser crop (rows 28:-28, columns 416:-416 of
1080 x 1920) by the same factor (rows 7:-7, columns 104:-104), so the stitch is 256 x 1024 as in NAVSIM.

=======  ============================  ===========  ==============================
camera   translation (x, y, z) [m]      yaw [deg]    notes
=======  ============================  ===========  ==============================
cam_f0   (1.75,  0.00, 1.55)           0            looks forward, pitch 0, roll 0
cam_l0   (1.50,  0.55, 1.55)           +55          yaw to the left
cam_r0   (1.50, -0.55, 1.55)           -55          yaw to the right
=======  ============================  ===========  ==============================

The other five cameras (l1, l2, r1, r2, b0) are empty ``Camera()`` objects.

What is drawn
-------------
Sky (vertical gradient), grass, the drivable area (ROADBLOCK / INTERSECTION / CARPARK_AREA), kerbs (0.3 m
light-grey strip outside every road edge), lane markings (solid white edge lines 0.15..0.35 m inside the
edge, dashed white dividers between same-direction lanes, 3 m dash / 7 m gap, solid yellow centre line
between opposite directions, 0.2 m wide), white stop lines at signalised lane-connector entries and any
extra paint of ``LocalWorld.paint`` (zebra crossings); then, far to near (painter's algorithm; faces of one
box are convex and back-face culled), 3-D boxes: vehicles (body + darker cabin, red tail lights lit
bright when the vehicle decelerates harder than 1 m/s^2 or has braked to a stop), pedestrians (legs,
torso, head), cones / barriers / generic objects, and traffic lights (pole + head at the stop line, on
the right of the entry, lamps 0.45 m square -- about 1.5x real -- facing the approaching traffic,
the red (top) or green (bottom) lamp lit by the lane connector's state in that step).
The ground is coloured by inverse projection: each pixel below the horizon is cast onto z = 0 and its
ground point looked up in a :class:`GroundMap` (a 0.1 m BEV raster near the ego, 0.4 m far). Ground
beyond 250 m and the far field fade into haze. Colours are fixed; per-object colours come from a hash
of the object's token, so nothing here uses a random generator and the metric scene is untouched.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .ground_map import (  # noqa: F401  (re-exported: the renderer's ground map and labels)
    LABEL_GRASS,
    LABEL_KERB,
    LABEL_ROAD,
    LABEL_WHITE,
    LABEL_YELLOW,
    GroundMap,
    build_ground_map,
    lane_edges,
)

__all__ = [
    "IMAGE_SIZE",
    "FULL_SIZE",
    "CAMERA_SCALE",
    "RENDERED_CAMERAS",
    "CameraModel",
    "camera_models",
    "GroundMap",
    "build_ground_map",
    "RenderBox",
    "render_image",
    "project_points",
    "LABEL_GRASS",
    "LABEL_ROAD",
    "LABEL_KERB",
    "LABEL_WHITE",
    "LABEL_YELLOW",
]

FULL_SIZE = (1080, 1920)  # (height, width) of the NAVSIM originals
IMAGE_SIZE = (270, 480)  # (height, width) stored
CAMERA_SCALE = IMAGE_SIZE[1] / FULL_SIZE[1]  # 0.25
FOCAL_FULL, CX_FULL, CY_FULL = 1545.0, 960.0, 540.0
#: name -> (x, y, z) [m] in the LiDAR frame, yaw [deg] (left positive)
CAMERA_POSES = {
    "cam_l0": ((1.50, 0.55, 1.55), 55.0),
    "cam_f0": ((1.75, 0.0, 1.55), 0.0),
    "cam_r0": ((1.50, -0.55, 1.55), -55.0),
}
RENDERED_CAMERAS = tuple(CAMERA_POSES)

PALETTE = np.array([[96, 128, 72], [88, 88, 92], [182, 182, 176], [236, 236, 236], [232, 188, 40]], np.float32)
HAZE = np.array([196, 208, 218], np.float32)
SKY_TOP, SKY_HORIZON = np.array([110, 160, 215], np.float32), np.array([200, 218, 232], np.float32)
HAZE_LEVELS = 32
_hz = (np.arange(HAZE_LEVELS) / (HAZE_LEVELS - 1))[None, :, None]
_GROUND_LUT = (
    np.rint(PALETTE[:, None] * (1 - _hz) + HAZE * _hz).reshape(-1, 3).astype(np.uint8)
)  # (label * levels + haze)


# ---------------------------------------------------------------------------------------------- cameras
@dataclass(frozen=True)
class CameraModel:
    """One pinhole camera at the stored resolution: K (3, 3) [px], R (3, 3) cam->LiDAR, t (3,) [m], size (H, W)."""

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: Tuple[int, int]


def _rotation(yaw_deg: float) -> np.ndarray:
    y = np.deg2rad(yaw_deg)
    fwd = np.array([np.cos(y), np.sin(y), 0.0])
    right = np.array([np.sin(y), -np.cos(y), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    return np.stack([right, down, fwd], 1)  # columns: camera x, y, z axes in the LiDAR frame


def camera_models() -> Dict[str, CameraModel]:
    """The three rendered cameras at the stored resolution (see the module docstring)."""
    s = CAMERA_SCALE
    K = np.array([[FOCAL_FULL * s, 0, CX_FULL * s], [0, FOCAL_FULL * s, CY_FULL * s], [0, 0, 1.0]])
    return {
        n: CameraModel(n, K.copy(), _rotation(yaw), np.array(t, float), IMAGE_SIZE)
        for n, (t, yaw) in CAMERA_POSES.items()
    }


def project_points(cam: CameraModel, pts: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(N, 3) LiDAR-frame points -> ((N, 2) pixel coordinates (u, v) [px], (N,) depth Z [m]; Z <= 0 is behind)."""
    pts = np.asarray(pts, np.float64).reshape(-1, 3)
    pc = (pts - cam.t) @ cam.R  # = R^T (p - t)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([cam.K[0, 0] * pc[:, 0] / z + cam.K[0, 2], cam.K[1, 1] * pc[:, 1] / z + cam.K[1, 2]], 1)
    return uv, z


_RAY_CACHE: Dict[str, Tuple[np.ndarray, ...]] = {}


def _pixel_rays(cam: CameraModel):
    """Per-camera constants: ground-pixel flat indices, their ground points in the LiDAR frame, haze weight; sky
    colour."""
    key = cam.name + repr(cam.K.tolist()) + repr(cam.t.tolist()) + repr(cam.R.tolist())
    if key in _RAY_CACHE:
        return _RAY_CACHE[key]
    H, W = cam.size
    v, u = np.mgrid[0:H, 0:W].astype(np.float64) + 0.5
    d_cam = np.stack([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], np.ones_like(u)], -1)
    d = d_cam @ cam.R.T  # LiDAR-frame directions
    dz = d[..., 2].ravel()
    idx = np.flatnonzero(dz < -1e-6)
    tt = -cam.t[2] / dz[idx]
    gx = cam.t[0] + tt * d[..., 0].ravel()[idx]
    gy = cam.t[1] + tt * d[..., 1].ravel()[idx]
    dist = np.hypot(gx - cam.t[0], gy - cam.t[1])
    haze = np.minimum(np.rint(np.clip(dist / 250.0, 0.0, 1.0) ** 1.5 * (HAZE_LEVELS - 1)), HAZE_LEVELS - 1).astype(
        np.int64
    )
    elev = np.clip(d[..., 2] / np.linalg.norm(d, axis=-1), 0.0, 0.5) / 0.5
    sky = (SKY_HORIZON[None, None] * (1 - elev[..., None]) + SKY_TOP[None, None] * elev[..., None]).reshape(-1, 3)
    out = (idx, gx, gy, haze, np.rint(sky).astype(np.uint8))
    _RAY_CACHE[key] = out
    return out


# ------------------------------------------------------------------------------------------------- boxes
@dataclass
class RenderBox:
    """A box in the LiDAR frame: centre (x, y) [m], bottom z0 and top z1 [m], heading [rad], length, width [m],
    colour RGB 0..255, and optional ``decals``: (face, (a0, a1, z0, z1), rgb) small quads drawn on a face
    ('rear' / 'front' along -x / +x of the box; a = lateral offset [m] along the box's +y (left), z [m] above
    ground)."""

    x: float
    y: float
    z0: float
    z1: float
    heading: float
    length: float
    width: float
    color: Tuple[float, float, float]
    decals: List[Tuple[str, Tuple[float, float, float, float], Tuple[float, float, float]]] = field(
        default_factory=list
    )

    def corners(self) -> np.ndarray:
        """(8, 3): bottom ring (+x+y, -x+y, -x-y, +x-y) then top ring."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        lx = np.array([1, -1, -1, 1]) * self.length / 2
        ly = np.array([1, 1, -1, -1]) * self.width / 2
        x = self.x + c * lx - s * ly
        y = self.y + s * lx + c * ly
        bottom = np.stack([x, y, np.full(4, self.z0)], 1)
        top = np.stack([x, y, np.full(4, self.z1)], 1)
        return np.concatenate([bottom, top], 0)


_FACES = {  # corner indices (outward, counter-clockwise seen from outside is not needed: convex fill), shade
    "top": ((4, 5, 6, 7), 1.0),
    "bottom": ((0, 3, 2, 1), 0.5),
    "front": ((0, 3, 7, 4), 0.85),
    "rear": ((1, 5, 6, 2), 0.8),
    "left": ((0, 4, 5, 1), 0.7),
    "right": ((3, 2, 6, 7), 0.65),
}


def _clip_near(poly: np.ndarray, near: float = 0.2) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (K, 3) to Z >= near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


def _fill_convex(img: np.ndarray, uv: np.ndarray, color: np.ndarray) -> None:
    """Fill the convex polygon uv (K, 2) [px] into img (H, W, 3) uint8 with ``color``, sampling pixel centres."""
    H, W = img.shape[:2]
    c0, c1 = int(max(np.floor(uv[:, 0].min()), 0)), int(min(np.ceil(uv[:, 0].max()), W))
    r0, r1 = int(max(np.floor(uv[:, 1].min()), 0)), int(min(np.ceil(uv[:, 1].max()), H))
    if c1 <= c0 or r1 <= r0:
        return
    area = np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1])
    if abs(area) < 1e-9:
        return
    if area < 0:
        uv = uv[::-1]
    u = np.arange(c0, c1, dtype=np.float32)[None, :] + 0.5
    v = np.arange(r0, r1, dtype=np.float32)[:, None] + 0.5
    inside = np.ones((r1 - r0, c1 - c0), bool)
    for i in range(len(uv)):
        a, b = uv[i], uv[(i + 1) % len(uv)]
        inside &= (np.float32(b[0] - a[0]) * (v - np.float32(a[1]))) >= (
            np.float32(b[1] - a[1]) * (u - np.float32(a[0]))
        )
    img[r0:r1, c0:c1][inside] = color


def _draw_quad(img, cam: CameraModel, pts_lidar: np.ndarray, color) -> None:
    pc = (pts_lidar - cam.t) @ cam.R
    pc = _clip_near(pc)
    if len(pc) < 3:
        return
    uv = np.stack([cam.K[0, 0] * pc[:, 0] / pc[:, 2] + cam.K[0, 2], cam.K[1, 1] * pc[:, 1] / pc[:, 2] + cam.K[1, 2]], 1)
    _fill_convex(img, uv, np.clip(np.rint(np.asarray(color, np.float64)), 0, 255).astype(np.uint8))


def _draw_box(img, cam: CameraModel, box: RenderBox) -> None:
    C = box.corners()
    pc = (C - cam.t) @ cam.R
    if np.all(pc[:, 2] < 0.2):
        return
    if np.all(pc[:, 2] > 0.2):
        u = cam.K[0, 0] * pc[:, 0] / pc[:, 2] + cam.K[0, 2]
        v = cam.K[1, 1] * pc[:, 1] / pc[:, 2] + cam.K[1, 2]
        if u.max() < 0 or u.min() > cam.size[1] or v.max() < 0 or v.min() > cam.size[0]:
            return
    centre = C.mean(0)
    base = np.asarray(box.color, np.float32)
    visible = {}
    for name, (idx, shade) in _FACES.items():
        fc = C[list(idx)].mean(0)
        normal = fc - centre
        if name in ("top", "bottom"):
            normal = np.array([0.0, 0.0, 1.0 if name == "top" else -1.0])
        visible[name] = float(np.dot(normal, cam.t - fc)) > 0
        if visible[name]:
            _draw_quad(img, cam, C[list(idx)], base * shade)
    c, s = np.cos(box.heading), np.sin(box.heading)
    fwd, left = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    for face, (a0, a1, z0, z1), rgb in box.decals:
        if not visible.get(face, False):
            continue
        sign = 1.0 if face == "front" else -1.0
        o = np.array([box.x, box.y, 0.0]) + fwd * sign * (box.length / 2 + 0.02)
        ax = left
        q = np.array(
            [o + ax * a0 + [0, 0, z0], o + ax * a1 + [0, 0, z0], o + ax * a1 + [0, 0, z1], o + ax * a0 + [0, 0, z1]]
        )
        _draw_quad(img, cam, q, rgb)


def render_image(
    cam: CameraModel, ground: Optional[GroundMap], ego_pose_local: Sequence[float], boxes: Sequence[Sequence[RenderBox]]
) -> np.ndarray:
    """One (H, W, 3) uint8 RGB image.

    ground: the scene's GroundMap (local frame) or None (grass); ego_pose_local: (x, y, heading) of the frame's
    rear axle in the local frame; boxes: groups of RenderBox in the LiDAR frame (one group per object, drawn
    together), painted far to near by the group's nearest distance to the camera."""
    if cam.K.shape != (3, 3) or cam.R.shape != (3, 3) or np.shape(cam.t) != (3,):
        raise ValueError(f"camera {cam.name}: K and R must be (3, 3) and t (3,)")
    H, W = cam.size
    idx, gx, gy, haze, sky = _pixel_rays(cam)
    img = sky.copy()
    x0, y0, h0 = (float(v) for v in ego_pose_local)
    c, s = np.cos(h0), np.sin(h0)
    lx, ly = x0 + c * gx - s * gy, y0 + s * gx + c * gy
    labels = ground.lookup(lx, ly) if ground is not None else np.zeros(len(idx), np.uint8)
    img[idx] = _GROUND_LUT[labels.astype(np.int64) * HAZE_LEVELS + haze]
    img = img.reshape(H, W, 3)
    groups = [g for g in boxes if len(g)]
    dist = [min(np.hypot(b.x - cam.t[0], b.y - cam.t[1]) for b in g) for g in groups]
    for k in np.argsort(dist)[::-1]:
        for b in groups[k]:
            _draw_box(img, cam, b)
    return img


# ------------------------------------------------------------------------------------- object appearance
_CAR_COLORS = [
    (200, 200, 205),
    (40, 40, 45),
    (150, 30, 30),
    (30, 60, 140),
    (120, 125, 130),
    (225, 225, 220),
    (60, 100, 70),
    (170, 140, 90),
]
BRAKE_ON, BRAKE_OFF = (255, 24, 24), (110, 20, 20)
LAMP_RED_ON, LAMP_GREEN_ON, LAMP_OFF = (255, 0, 0), (0, 235, 90), (40, 40, 40)


def _hash_index(token: str, n: int) -> int:
    return int(hashlib.sha1(token.encode()).hexdigest()[:8], 16) % n


def object_boxes(
    token: str, type_: str, x: float, y: float, heading: float, size: Sequence[float], braking: bool = False
) -> List[RenderBox]:
    """The RenderBoxes of one tracked object (LiDAR frame, box centre (x, y), size (length, width, height) [m])."""
    L, Wd, Hh = (float(v) for v in size)
    if type_ == "VEHICLE":
        col = _CAR_COLORS[_hash_index(token, len(_CAR_COLORS))]
        z_body = 0.62 * Hh
        lamp = BRAKE_ON if braking else BRAKE_OFF
        decals = [
            ("rear", (-Wd / 2 + 0.1, -Wd / 2 + 0.5, 0.42 * Hh, 0.58 * Hh), lamp),
            ("rear", (Wd / 2 - 0.5, Wd / 2 - 0.1, 0.42 * Hh, 0.58 * Hh), lamp),
            ("front", (-Wd / 2 + 0.1, -Wd / 2 + 0.45, 0.42 * Hh, 0.55 * Hh), (235, 235, 205)),
            ("front", (Wd / 2 - 0.45, Wd / 2 - 0.1, 0.42 * Hh, 0.55 * Hh), (235, 235, 205)),
        ]
        c, s = np.cos(heading), np.sin(heading)
        off = -0.08 * L
        return [
            RenderBox(x, y, 0.15, z_body, heading, L, Wd, col, decals),
            RenderBox(x + c * off, y + s * off, z_body, Hh, heading, 0.55 * L, 0.92 * Wd, (45, 55, 70)),
        ]
    if type_ in ("PEDESTRIAN", "BICYCLE"):
        shirt = [(200, 40, 160), (230, 120, 20), (30, 140, 200), (220, 200, 30)][_hash_index(token, 4)]
        return [
            RenderBox(x, y, 0.0, 0.48 * Hh, heading, 0.3, 0.45, (40, 40, 80)),
            RenderBox(x, y, 0.48 * Hh, 0.86 * Hh, heading, 0.35, 0.55, shirt),
            RenderBox(x, y, 0.86 * Hh, Hh, heading, 0.25, 0.25, (225, 180, 150)),
        ]
    if type_ == "TRAFFIC_CONE":
        return [
            RenderBox(x, y, 0.0, 0.45 * Hh, heading, L, Wd, (255, 110, 10)),
            RenderBox(x, y, 0.45 * Hh, 0.65 * Hh, heading, 0.7 * L, 0.7 * Wd, (245, 245, 245)),
            RenderBox(x, y, 0.65 * Hh, Hh, heading, 0.5 * L, 0.5 * Wd, (255, 110, 10)),
        ]
    if type_ == "BARRIER":
        return [
            RenderBox(x, y, 0.0, 0.5 * Hh, heading, L, Wd, (230, 40, 30)),
            RenderBox(x, y, 0.5 * Hh, Hh, heading, L, Wd, (245, 245, 245)),
        ]
    return [RenderBox(x, y, 0.0, Hh, heading, L, Wd, (150, 150, 120))]


def traffic_light_boxes(x: float, y: float, facing: float, red: bool) -> List[RenderBox]:
    """Pole (3.8 m) and signal head at (x, y) [m] (LiDAR frame) whose lamps face direction ``facing`` [rad]."""
    lamps = [
        ("front", (-0.225, 0.225, 3.25, 3.70), LAMP_RED_ON if red else LAMP_OFF),
        ("front", (-0.225, 0.225, 2.65, 3.10), LAMP_OFF if red else LAMP_GREEN_ON),
    ]
    c, s = np.cos(facing), np.sin(facing)
    return [
        RenderBox(x - 0.3 * c, y - 0.3 * s, 0.0, 3.8, facing, 0.15, 0.15, (70, 70, 70)),
        RenderBox(x, y, 2.55, 3.8, facing, 0.35, 0.6, (25, 25, 25), lamps),
    ]


def signal_entries(map_objects, connectors: Sequence[str]) -> List[Tuple[np.ndarray, np.ndarray, float, List[str]]]:
    """Entries of the given lane connectors, grouped: (centre (2,), direction (2,) unit, lane width [m], connector ids).

    Synthetic connector rings are bands: ring[0] is the right corner of the entry and ring[-1] the left one."""
    by_tok = {o.token: o for o in map_objects}
    groups: List[Tuple[np.ndarray, np.ndarray, float, List[str]]] = []
    for lc in connectors:
        o = by_tok.get(lc)
        if o is None:
            continue
        ring = np.asarray(o.exterior, np.float64)
        a, b = ring[0], ring[-1]
        centre = (a + b) / 2
        d = ring[1] - ring[0]
        d = d / max(np.linalg.norm(d), 1e-9)
        for g in groups:
            if np.linalg.norm(g[0] - centre) < 0.5:
                g[3].append(lc)
                break
        else:
            groups.append((centre, d, float(np.linalg.norm(b - a)), [lc]))
    return groups


def stop_line(centre: np.ndarray, d: np.ndarray, width: float) -> np.ndarray:
    """Ring (4, 2) of a 0.4 m stop line across a lane entry, just before it."""
    n = np.array([-d[1], d[0]])
    back = centre - 0.5 * d
    return np.array([centre + n * width / 2, back + n * width / 2, back - n * width / 2, centre - n * width / 2])
