"""The scene file's layout (``*.scene.npz``, docs/scene_format.md): its format name and version, the members a
file may hold and the size limits the bounded reader enforces. Shared by the writer (scenes/scene_file_write.py),
the validation (scenes/scene_file_checks.py) and the reader (scenes/scene_file_read.py)."""

from __future__ import annotations

import re

from ..common import dataclasses as nd

FORMAT_NAME = "drivedpo-scene"
FORMAT_VERSION = 1
#: version of the optional ``lane_graph`` header block (and its ``lane_graph_*`` members)
LANE_GRAPH_VERSION = 1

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
#: the arrays of one camera of one frame: members ``cam_<i>_<camera>_<attr>``
CAMERA_ATTRS = ("image", "sensor2lidar_rotation", "sensor2lidar_translation", "intrinsics")
#: the members a file holds per sensor frame (``lidar_<i>``, ``cam_<i>_<camera>_<attr>``), listed by its header
SENSOR_MEMBER_RE = re.compile(
    r"^(?:lidar_\d{1,4}|cam_\d{1,4}_(?:" + "|".join(nd.CAMERA_NAMES) + r")_(?:" + "|".join(CAMERA_ATTRS) + r"))$"
)
