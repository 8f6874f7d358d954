"""OpenScene log frames and sensor blobs of a scene, as NAVSIM reads them (``drivedpo scenes export-navsim``).

:func:`scene_to_log` turns a NAVSIM-shaped scene (``common/dataclasses.py``: 14 frames, 4 history + 10 future at
2 Hz, global ego poses) into the list of OpenScene frame dicts of one log, with the keys that NAVSIM's
``navsim/common/dataclasses.py`` reads (``token``, ``timestamp``, ``log_name``, ``scene_token``,
``map_location``, ``roadblock_ids``, ``traffic_lights``, ``ego2global_translation`` / ``_rotation``,
``ego_dynamic_state``, ``driving_command``, ``anns``, ``cams``, ``lidar_path``) plus the usual OpenScene extras
(``ego2global``, ``lidar2ego_*``, ``frame_idx``, ...), and writes the sensors of every frame that has them:
``SPLIT_DIR/<log>/CAM_*/<token>.jpg`` (the rendered cameras; a camera the renderer does not draw gets a flat
grey 480 x 270 image) and ``MergedPointCloud/<token>.pcd`` (binary PCD with the fields
``x y z intensity ring lidar_info`` that nuPlan's ``LidarPointCloud.from_buffer(..., "pcd")`` parses).
"""

from __future__ import annotations

import hashlib
import os
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..common.atomic import atomic_write_bytes
from .openscene_map import LOCATION

CAMS = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
#: (height, width) of the grey image of a camera without a rendering
GREY_SHAPE = (270, 480)
#: intrinsics of a camera without calibration (pixels)
DEFAULT_INTRINSICS = [[400.0, 0, 240.0], [0, 400.0, 135.0], [0, 0, 1]]


def _quat_wxyz(yaw: float) -> List[float]:
    """Rotation about z by ``yaw`` [rad] as a (w, x, y, z) quaternion."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def pcd_bytes(pc: np.ndarray) -> bytes:
    """Binary PCD with x y z intensity ring lidar_info (float32), from a NAVSIM (6, N) array."""
    pc = np.asarray(pc, np.float32).reshape(6, -1)
    n = pc.shape[1]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity ring lidar_info\n"
        "SIZE 4 4 4 4 4 4\nTYPE F F F F F F\nCOUNT 1 1 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    return header.encode() + np.ascontiguousarray(pc.T).tobytes()


def _jpeg(image: np.ndarray, **save_kwargs) -> bytes:
    from io import BytesIO

    from PIL import Image

    buf = BytesIO()
    Image.fromarray(np.asarray(image, np.uint8)).save(buf, format="JPEG", **save_kwargs)
    return buf.getvalue()


def _field(camera, name: str, default) -> np.ndarray:
    """A camera's calibration array, or ``default`` for a camera the renderer does not draw."""
    value = getattr(camera, name, None)
    return np.asarray(default if value is None else value, np.float64)


def traffic_lights(frame, connector_ids: Optional[Dict[str, int]]) -> List[Tuple[int, bool]]:
    """OpenScene's ``traffic_lights`` of a frame: [] without ``connector_ids`` (NAVSIM v1.1 does not score
    traffic lights), else its (map lane-connector fid, is_red) pairs (``connector_ids``: {synthetic
    lane-connector token: map fid})."""
    if connector_ids is None:
        return []
    out = []
    for token, red in frame.traffic_lights:
        if token not in connector_ids:
            raise ValueError(
                f"frame {frame.token}: traffic_lights: {token!r} is not a lane connector of the scene's map"
            )
        out.append((int(connector_ids[token]), bool(red)))
    return out


def _cameras(fr, log_name: str, split_dir: str, grey: Dict, write: bool) -> Dict[str, Dict]:
    """The ``cams`` entry of a frame; writes its JPEGs under ``split_dir`` when ``write``."""
    cams: Dict[str, Dict] = {}
    for cam in CAMS:
        rel = f"{log_name}/{cam}/{fr.token}.jpg"
        c_obj = getattr(fr.cameras, cam.lower(), None)
        img = getattr(c_obj, "image", None)
        if write:
            if img is not None:
                data = _jpeg(img, quality=90)
            else:
                data = grey.setdefault(GREY_SHAPE, _jpeg(np.full((*GREY_SHAPE, 3), 128, np.uint8)))
            atomic_write_bytes(os.path.join(split_dir, rel), data)
        cams[cam] = dict(
            data_path=rel,
            sensor2lidar_rotation=_field(c_obj, "sensor2lidar_rotation", np.eye(3)),
            sensor2lidar_translation=_field(c_obj, "sensor2lidar_translation", np.zeros(3)),
            cam_intrinsic=_field(c_obj, "intrinsics", DEFAULT_INTRINSICS),
            distortion=np.zeros(5, np.float64),
        )
    return cams


def _pose_fields(status) -> Dict:
    """The ego pose entries of a frame dict (global frame; z = 0)."""
    pose = np.asarray(status.ego_pose, np.float64)
    e2g = np.eye(4)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    e2g[:2, :2] = [[c, -s], [s, c]]
    e2g[:2, 3] = pose[:2]
    return dict(
        lidar2ego_translation=[1.5, 0.0, 1.8],
        lidar2ego_rotation=[1.0, 0.0, 0.0, 0.0],
        ego2global_translation=[float(pose[0]), float(pose[1]), 0.0],
        ego2global_rotation=_quat_wxyz(float(pose[2])),
        ego2global=e2g,
        lidar2ego=np.eye(4),
        lidar2global=e2g,
    )


def scene_to_log(
    record,
    rb_ids: Dict[str, str],
    log_name: str,
    split: str,
    out: str,
    grey: Dict,
    connector_ids: Optional[Dict[str, int]] = None,
) -> List[Dict]:
    """The OpenScene frame dicts of one scene (``record.scene``); writes its sensor blobs under
    ``out/sensor_blobs/<split>/<log_name>/``. ``rb_ids``: {synthetic roadblock id: map fid}
    (:meth:`~.openscene_map.MapBuilder.add_scene`); ``grey``: a cache of the grey JPEG shared by the calls of
    one export; ``connector_ids``: see :func:`traffic_lights`."""
    scene = record.scene
    split_dir = os.path.join(out, "sensor_blobs", split)
    for c in CAMS + ("MergedPointCloud",):
        os.makedirs(os.path.join(split_dir, log_name, c), exist_ok=True)
    frames = []
    scene_token = scene.scene_metadata.scene_token
    n = len(scene.frames)
    for k, fr in enumerate(scene.frames):
        st = fr.ego_status
        ann = fr.annotations
        has_sensors = fr.lidar is not None and getattr(fr.lidar, "lidar_pc", None) is not None
        cams = _cameras(fr, log_name, split_dir, grey, has_sensors)
        lidar_rel = f"{log_name}/MergedPointCloud/{fr.token}.pcd"
        if has_sensors:
            atomic_write_bytes(os.path.join(split_dir, lidar_rel), pcd_bytes(fr.lidar.lidar_pc))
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
                **_pose_fields(st),
                ego_dynamic_state=[
                    float(st.ego_velocity[0]),
                    float(st.ego_velocity[1]),
                    float(st.ego_acceleration[0]),
                    float(st.ego_acceleration[1]),
                ],
                driving_command=np.asarray(st.driving_command, np.int64),
                traffic_lights=traffic_lights(fr, connector_ids),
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
