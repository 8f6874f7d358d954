"""Versioned on-disk scene format (``*.scene.npz``): a NAVSIM-shaped Scene plus its MetricScene.

One compressed ``.npz`` per scene (no pickle: loaded with ``allow_pickle=False``). Member ``header`` is a
UTF-8 JSON document (uint8 array) with the format name and version, strings and lists; every other member
is a plain numeric array. Loading validates every field (presence, dtype, shape, finiteness, cross-field
consistency) and raises :class:`SceneFormatError` naming the file, the field and the reason.
Writes are atomic (temporary file + ``os.replace``). Layout: docs/scene_format.md.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ..common.atomic import atomic_open
from ..common.config_files import parse_json_text
from ..common.errors import SceneFormatError
from .lane_graph import LaneGraph
from .metric_scene import MetricScene
from .scene_file_checks import check_members, validate_header
from .scene_file_layout import (  # noqa: F401  (re-exported: the scene-file layout's public names)
    FIXED_MEMBERS,
    FORMAT_NAME,
    FORMAT_VERSION,
    LANE_GRAPH_MEMBERS,
    LANE_GRAPH_VERSION,
    MAX_HEADER_BYTES,
    MAX_SCENE_BYTES,
    MAX_SCENE_FILE_BYTES,
    SENSOR_SCENE_MEMBERS,
)
from .scene_file_read import read_npz, unpack_lane_graph, unpack_metric, unpack_scene
from .scene_file_write import pack_lane_graph, pack_metric, pack_scene, write_npz

#: the bounded archive reader under its former name (tests/reliability reads a scene archive through it)
_read_npz = read_npz

SCENE_SUFFIX = ".scene.npz"
MANIFEST_NAME = "manifest.json"
#: sub-folder of a suite holding the extra frames of a two-stage suite (``scenes generate --two-stage K``):
#: :func:`list_scene_files` leaves it out unless asked, so caches, anchors and training never see those frames
TWO_STAGE_DIR = "two_stage"
#: the two-stage suite's mapping file (NAVSIM's ``reactive_all_mapping``), next to ``manifest.json``
TWO_STAGE_MAPPING_NAME = "two_stage_mapping.yaml"


@dataclass
class SceneRecord:
    """What one scene file holds: the scoring world, and (optionally) the NAVSIM-shaped sensor Scene."""

    metric: MetricScene
    scene: Optional[Any] = None  # common.dataclasses.Scene, None for imported (JSON / metric-cache) scenes
    #: lanes / lane connectors with baselines and speed limits for reactive IDM traffic (scenes/lane_graph.py);
    #: None when the file has none (every file written before the block existed)
    lane_graph: Optional[LaneGraph] = None

    @property
    def token(self) -> str:
        return self.metric.token


def save_scene(path: str, record: SceneRecord) -> None:
    """Write ``record`` to ``path`` atomically (validated first, so a bad record never reaches disk). A record
    without a lane graph writes exactly the members and header it did before the block existed."""
    arrays: Dict[str, np.ndarray] = {}
    header: Dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION}
    header["metric"] = pack_metric(record.metric, arrays)
    header["scene"] = pack_scene(record.scene, arrays) if record.scene is not None else None
    if record.lane_graph is not None:
        header["lane_graph"] = pack_lane_graph(record.lane_graph, arrays)
    validate_header(path, header, arrays)  # never write what we could not read back
    arrays["header"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    with atomic_open(path, "wb") as fh:
        write_npz(fh, arrays)


def load_scene(path: str, with_sensors: bool = True) -> SceneRecord:
    """Read and validate a ``*.scene.npz`` file. ``with_sensors=False`` skips building the sensor Scene."""
    arrays = read_npz(path)
    if "header" not in arrays:
        raise SceneFormatError(path, "header", "missing (not a drivedpo scene file)")
    try:
        text = arrays.pop("header").tobytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneFormatError(path, "header", f"not valid JSON ({e})") from None
    # the one bounded JSON parser (common.config_files): nesting checked before parsing, duplicate keys refused
    header = parse_json_text(
        text, lambda key, reason: SceneFormatError(path, "header" if key == "<document>" else f"header.{key}", reason)
    )
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise SceneFormatError(
            path,
            "header.format",
            f"expected '{FORMAT_NAME}', got {header.get('format') if isinstance(header, dict) else header!r}",
        )
    if header.get("version") != FORMAT_VERSION:
        raise SceneFormatError(
            path,
            "header.version",
            f"unknown format version {header.get('version')!r} (this build reads version {FORMAT_VERSION})",
        )
    validate_header(path, header, arrays)
    check_members(path, header, arrays)
    try:
        metric = unpack_metric(header["metric"], arrays)
        scene = unpack_scene(header["scene"], arrays) if (with_sensors and header.get("scene") is not None) else None
        lg = header.get("lane_graph")
        graph = unpack_lane_graph(lg, arrays) if lg is not None else None
    except SceneFormatError:
        raise
    except (ValueError, TypeError, KeyError, IndexError, AttributeError) as e:  # a header that passed validate_header
        # but does not hold what it names (e.g. a pose of two values: "not enough values to unpack"): name the file
        raise SceneFormatError(path, "header", f"malformed ({type(e).__name__}: {e})") from None
    return SceneRecord(metric, scene, graph)


def list_scene_files(directory: str, include_two_stage: bool = False) -> List[str]:
    """Sorted scene files (``*.scene.npz``) under ``directory`` (recursively). The extra frames of a two-stage
    suite (``directory/two_stage/``, :data:`TWO_STAGE_DIR`) only with ``include_two_stage``."""
    out = []
    skip = os.path.normpath(os.path.join(directory, TWO_STAGE_DIR))
    for root, dirs, files in os.walk(directory):
        if not include_two_stage and os.path.normpath(root) == os.path.normpath(directory):
            dirs[:] = [d for d in dirs if os.path.normpath(os.path.join(root, d)) != skip]
        out.extend(os.path.join(root, f) for f in files if f.endswith(SCENE_SUFFIX))
    return sorted(out)


def prepare_scene_dir(directory: str, planned: Sequence[str], force: bool = False) -> int:
    """Make ``directory`` ready for a suite of the scene files ``planned`` (paths relative to it). Allowed without
    ``force``: a missing or empty directory, or one whose scene files are all planned ones (an interrupted or
    repeated run of the same command, or a smaller suite of the same seed: resumed, the manifest rewritten).
    Scene files of another suite (another seed, families or a larger ``n``), which a later ``cache build
    --scenes`` would take in, are refused (:class:`OutputRefusedError`) unless ``force``, which removes our own
    files only (every ``*.scene.npz``, our temporary ``.npz`` files, ``manifest.json``, ``two_stage_mapping.yaml``)
    and nothing else.
    Returns the number of files removed."""
    from ..common.atomic import TMP_PREFIX
    from ..common.errors import OutputRefusedError

    if not os.path.isdir(directory):
        if os.path.lexists(directory):
            raise OutputRefusedError(directory, "--out exists and is not a directory")
        return 0
    keep = {os.path.normpath(p) for p in planned}
    stale = [
        p
        for p in list_scene_files(directory, include_two_stage=True)
        if os.path.normpath(os.path.relpath(p, directory)) not in keep
    ]
    if not stale:
        return 0
    if not force:
        raise OutputRefusedError(
            directory,
            f"holds {len(stale)} scene files of another suite (e.g. {os.path.relpath(stale[0], directory)}); "
            "pass --force to remove its scene files and regenerate",
        )
    removed = 0
    for root, _, files in os.walk(directory):
        for f in files:
            if (
                f.endswith(SCENE_SUFFIX)
                or (f.startswith(TMP_PREFIX) and f.endswith(".npz"))
                or (f in (MANIFEST_NAME, TWO_STAGE_MAPPING_NAME) and root == directory)
            ):
                os.unlink(os.path.join(root, f))
                removed += 1
    return removed
