"""The optional NAVSIM v2 block of a metric scene (docs/scene_model.md, docs/scene_json.md, docs/pdms_v2.md).

NAVSIM v2.2's extended PDM score reads three things from a metric cache that v1.1 does not:

* ``ego_history``: the ego's past states (NAVSIM: the frames at -1.5, -1.0, -0.5 and 0 s, i.e.
  ``get_ego_past_trajectory(0, 1.5)``, which always ends with the current frame), for history comfort (HC); the
  JSON may end it with the current frame or leave the current frame out (it is then taken from ``ego``), told
  apart by the last state's time (:func:`history_with_current_frame`);
* ``human_trajectory``: the logged human future (8 poses at 0.5 s in the ego frame), scored alone for the
  human-agent false-positive filter; ``None`` for synthetic scenes (no filter, as NAVSIM);
* ``previous_states``: the simulated states of the trajectory the agent drove one frame earlier (0.5 s),
  for the two-frame extended comfort (EC); ``None`` when there is no previous frame (EC left out).

Traffic-light states are already in :class:`~.metric_scene.MetricScene` (``red_light_lane_connectors``).
All fields are float64, global coordinates, integer microseconds, like the rest of the metric scene.

Ego velocity / acceleration precision (``ego_status_dtype``): NAVSIM builds the ``EgoStatus`` of every log frame
with float32 velocity and acceleration (``Scene._build_ego_status``), so an original frame's values are float32
numbers in NAVSIM, and the parity fixtures hold exactly that. ``"float32"`` (the default) rounds the history's and
the current ego's values to float32 as NAVSIM does for a log; ``"float64"`` keeps them as given (a converter's own
simulator; NAVSIM's synthetic frames, whose ``EgoStatus`` is unpickled as it was stored, ``Scene.load_from_disk``).
The JSON form is the optional ``navsim_v2`` object of a ``pdm-scene/1`` file (:func:`v2_block_from_json`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Dict, Optional, Sequence

import numpy as np

from ..common.errors import SceneFormatError

#: columns of ``ego_history``: time [us], rear-axle pose (global), rear-axle velocity / acceleration (ego frame)
HISTORY_COLUMNS = ("time_us", "x", "y", "heading", "vx", "vy", "ax", "ay")
NUM_HUMAN_POSES = 8
HUMAN_INTERVAL_S = 0.5
NUM_SIM_STATES = 41
STATE_SIZE = 11
BLOCK_VERSION = 1
#: ``ego_status_dtype`` values: the precision of the ego velocity / acceleration (module docstring)
EGO_STATUS_DTYPES = ("float32", "float64")
DEFAULT_EGO_STATUS_DTYPE = "float32"
#: a history whose last state is less than this before ``ego.time_us`` (but not at it) is ambiguous: the current
#: frame with a wrong time, or a past frame? Half of the 0.1 s step at which NAVSIM samples the history for HC.
CURRENT_FRAME_GAP_US = 50000


@dataclass
class V2Block:
    """What NAVSIM v2.2's EPDMS needs beyond v1.1 (see the module docstring).

    ego_history: (K, 8) rows HISTORY_COLUMNS, oldest first, strictly increasing times, the last row the current
        frame (as NAVSIM's past trajectory); K = 0 (no history: HC = 1, as NAVSIM without a past trajectory) or
        K >= 2. Velocity / acceleration values are float32-representable unless ``ego_status_dtype`` is float64.
    human_trajectory: (8, 3) human rear-axle poses at 0.5 .. 4.0 s in the ego frame, or None (synthetic).
    previous_time_us: time of the previous frame [us] (0 < current - previous < 0.55 s), or None.
    previous_states: (41, 11) simulated states (NAVSIM StateIndex order, global) of the previous frame's
        submitted trajectory, or None.
    synthetic: True for NAVSIM's synthetic (second-stage) frames: no human filter.
    ego_status_dtype: ``"float32"`` (NAVSIM's log frames) or ``"float64"`` (values kept), module docstring.
    """

    ego_history: np.ndarray
    human_trajectory: Optional[np.ndarray] = None
    previous_time_us: Optional[int] = None
    previous_states: Optional[np.ndarray] = None
    synthetic: bool = False
    ego_status_dtype: str = DEFAULT_EGO_STATUS_DTYPE

    def __post_init__(self) -> None:
        h = np.asarray(self.ego_history, dtype=np.float64).reshape(-1, len(HISTORY_COLUMNS))
        self.ego_history = h
        if self.human_trajectory is not None:
            self.human_trajectory = np.asarray(self.human_trajectory, dtype=np.float64)
        if self.previous_states is not None:
            self.previous_states = np.asarray(self.previous_states, dtype=np.float64)

    @property
    def has_human(self) -> bool:
        return self.human_trajectory is not None and not self.synthetic

    @property
    def has_previous(self) -> bool:
        return self.previous_states is not None and self.previous_time_us is not None


def _num_array(path: str, value: Any, field: str, shape_tail: tuple, min_rows: int = 0) -> np.ndarray:
    if not isinstance(value, list):
        raise SceneFormatError(path, field, f"expected a list, got {type(value).__name__}")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneFormatError(path, field, "expected a rectangular array of numbers") from None
    if len(value) == 0:
        arr = arr.reshape((0,) + shape_tail)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        raise SceneFormatError(path, field, f"expected shape (n, {', '.join(map(str, shape_tail))}), got {arr.shape}")
    if len(arr) < min_rows:
        raise SceneFormatError(path, field, f"needs at least {min_rows} rows, has {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise SceneFormatError(path, field, "non-finite value")
    return arr


def ego_status_dtype_of(d: Any, path: str = "<json>") -> str:
    """The ``ego_status_dtype`` of a ``navsim_v2`` object (``"float32"`` when absent, or when there is no block):
    the precision the importer keeps the ego velocity / acceleration in, for the current ego and the history."""
    if not isinstance(d, dict) or d.get("ego_status_dtype") is None:
        return DEFAULT_EGO_STATUS_DTYPE
    v = d["ego_status_dtype"]
    if v not in EGO_STATUS_DTYPES:
        raise SceneFormatError(
            path,
            "navsim_v2.ego_status_dtype",
            f"expected 'float32' (NAVSIM's log frames, the default) or 'float64' (values kept), got {v!r}",
        )
    return v


def _as_dtype(values: np.ndarray, dtype: str) -> np.ndarray:
    """``values`` (float64) rounded to float32 and back for ``"float32"``, unchanged for ``"float64"``."""
    return values.astype(np.float32).astype(np.float64) if dtype == "float32" else values


def history_with_current_frame(
    path: str, rows: np.ndarray, current_time_us: Optional[int], current_state: Optional[Sequence[float]]
) -> np.ndarray:
    """The ego history ending with the current frame, as NAVSIM's ``past_human_trajectory`` always does.

    ``rows``: (K, 8) given states, times increasing. The last state's time decides, unambiguously:

    * equal to ``current_time_us``: the history already ends with the current frame (kept as given);
    * at least :data:`CURRENT_FRAME_GAP_US` before it: past frames only; the current frame is appended from
      ``current_state`` = (x, y, heading, vx, vy, ax, ay) of the ego (global rear-axle pose, ego-frame velocity and
      acceleration); one past state is then enough;
    * less than that before it: refused as ambiguous (a current frame with a wrong time, or a past frame?);
    * after it: refused.

    K = 0 stays empty (no history, HC = 1). ``current_time_us`` None (a block parsed without its scene): as given."""
    field = "navsim_v2.ego_history.states"
    if len(rows) == 0 or current_time_us is None:
        if len(rows) == 1:
            raise SceneFormatError(path, field, "needs 0 or at least 2 states")
        return rows
    last = int(rows[-1, 0])
    gap = int(current_time_us) - last
    if gap < 0:
        raise SceneFormatError(
            path, field, f"the last state (time_us {last}) is after the current frame (ego.time_us {current_time_us})"
        )
    if gap == 0:
        if len(rows) == 1:
            raise SceneFormatError(
                path, field, "only the current frame: give 0 states (no history) or past states as well"
            )
        return rows
    if gap < CURRENT_FRAME_GAP_US:
        raise SceneFormatError(
            path,
            field,
            f"ambiguous end: the last state is {gap} us before ego.time_us {current_time_us}; if it is the current "
            f"frame give it time_us {current_time_us} exactly; if it is a past frame it must be at least "
            f"{CURRENT_FRAME_GAP_US} us (0.05 s) before the current frame, which is then taken from 'ego'",
        )
    if current_state is None:
        raise SceneFormatError(
            path, field, f"ends {gap} us before the current frame, and no current ego state was given to append"
        )
    cur = np.concatenate([[float(current_time_us)], np.asarray(current_state, dtype=np.float64).reshape(7)])
    return np.vstack([rows, cur[None]])


def v2_block_from_json(
    d: Any, path: str = "<json>", current_time_us: Optional[int] = None, current_state: Optional[Sequence[float]] = None
) -> V2Block:
    """Parse and validate the ``navsim_v2`` object of a pdm-scene/1 document.

    ``current_time_us``: the scene's ``ego.time_us``; ``current_state``: the current ego (x, y, heading, vx, vy, ax,
    ay; velocity / acceleration already at the block's ``ego_status_dtype``), appended to a history that leaves the
    current frame out (:func:`history_with_current_frame`). ``scene_type`` defaults to ``"original"`` when the block
    has a ``human_trajectory`` and to ``"synthetic"`` when it has none: NAVSIM's metric cache holds a human
    trajectory exactly on its original frames (``MetricCacheProcessor.compute_metric_cache``)."""
    if not isinstance(d, dict):
        raise SceneFormatError(path, "navsim_v2", f"expected an object, got {type(d).__name__}")
    version = d.get("version", BLOCK_VERSION)
    if version != BLOCK_VERSION:
        raise SceneFormatError(path, "navsim_v2.version", f"unsupported version {version!r} (expected {BLOCK_VERSION})")
    dtype = ego_status_dtype_of(d, path)
    hum = d.get("human_trajectory")
    scene_type = d.get("scene_type")
    if scene_type is None:
        scene_type = "original" if hum is not None else "synthetic"
    if scene_type not in ("original", "synthetic"):
        raise SceneFormatError(path, "navsim_v2.scene_type", f"expected 'original' or 'synthetic', got {scene_type!r}")
    hist = d.get("ego_history", {"states": []})
    if not isinstance(hist, dict):
        raise SceneFormatError(path, "navsim_v2.ego_history", "expected an object")
    cols = hist.get("columns", list(HISTORY_COLUMNS))
    if list(cols) != list(HISTORY_COLUMNS):
        raise SceneFormatError(path, "navsim_v2.ego_history.columns", f"expected {list(HISTORY_COLUMNS)}, got {cols}")
    rows = _num_array(path, hist.get("states", []), "navsim_v2.ego_history.states", (len(HISTORY_COLUMNS),))
    if len(rows):
        t = rows[:, 0]
        if np.any(t != np.round(t)) or np.any(np.diff(t) <= 0):
            raise SceneFormatError(path, "navsim_v2.ego_history.states", "times must be increasing integers [us]")
        rows[:, 4:8] = _as_dtype(rows[:, 4:8], dtype)  # NAVSIM's EgoStatus of a log frame is float32
    rows = history_with_current_frame(path, rows, current_time_us, current_state)
    human = None
    if hum is not None:
        if not isinstance(hum, dict):
            raise SceneFormatError(path, "navsim_v2.human_trajectory", "expected an object")
        iv = hum.get("interval_s", HUMAN_INTERVAL_S)
        if not isinstance(iv, (int, float)) or abs(float(iv) - HUMAN_INTERVAL_S) > 1e-12:
            raise SceneFormatError(path, "navsim_v2.human_trajectory.interval_s", f"expected 0.5, got {iv!r}")
        human = _num_array(path, hum.get("poses"), "navsim_v2.human_trajectory.poses", (3,), NUM_HUMAN_POSES)
        if len(human) != NUM_HUMAN_POSES:
            raise SceneFormatError(path, "navsim_v2.human_trajectory.poses", f"expected 8 poses, got {len(human)}")
    prev_t, prev_states = None, None
    prev = d.get("previous_frame")
    if prev is not None:
        if not isinstance(prev, dict):
            raise SceneFormatError(path, "navsim_v2.previous_frame", "expected an object")
        prev_t = prev.get("time_us")
        if not isinstance(prev_t, int) or isinstance(prev_t, bool):
            raise SceneFormatError(path, "navsim_v2.previous_frame.time_us", "expected an integer [us]")
        if current_time_us is not None and not (0 < current_time_us - prev_t < 550000):
            raise SceneFormatError(
                path, "navsim_v2.previous_frame.time_us", "must be 0 < current - previous < 0.55 s (NAVSIM's gap)"
            )
        prev_states = _num_array(
            path, prev.get("simulated_states"), "navsim_v2.previous_frame.simulated_states", (STATE_SIZE,)
        )
        if len(prev_states) != NUM_SIM_STATES:
            raise SceneFormatError(
                path, "navsim_v2.previous_frame.simulated_states", f"expected 41 states, got {len(prev_states)}"
            )
    return V2Block(rows, human, prev_t, prev_states, scene_type == "synthetic", dtype)


def v2_block_to_json(b: V2Block) -> Dict[str, Any]:
    """The ``navsim_v2`` object for :class:`V2Block` (round-trips through :func:`v2_block_from_json`)."""
    rows = []
    for r in np.asarray(b.ego_history):
        rows.append([int(r[0])] + [float(v) for v in r[1:]])
    out: Dict[str, Any] = {
        "version": BLOCK_VERSION,
        "scene_type": "synthetic" if b.synthetic else "original",
        "ego_history": {"columns": list(HISTORY_COLUMNS), "states": rows},
    }
    if b.ego_status_dtype != DEFAULT_EGO_STATUS_DTYPE:  # written only when not the default: old exports unchanged
        out["ego_status_dtype"] = b.ego_status_dtype
    if b.human_trajectory is not None:
        out["human_trajectory"] = {"interval_s": HUMAN_INTERVAL_S, "poses": np.asarray(b.human_trajectory).tolist()}
    if b.previous_states is not None and b.previous_time_us is not None:
        out["previous_frame"] = {
            "time_us": int(b.previous_time_us),
            "simulated_states": np.asarray(b.previous_states).tolist(),
        }
    return out
