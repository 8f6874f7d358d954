"""2 Hz annotation frames -> the 10 Hz observation grid, as NAVSIM v1.1 builds its metric-cache observation.

Mirrors the semantics of NAVSIM's ``MetricCacheProcessor._interpolate_gt_observation`` (docs/pdms.md §6):
per track token (first-seen order) the samples (t, x, y, heading, vx, vy) of the frames where it appears are
interpolated linearly over time (headings unwrapped first, wrapped back with atan2); a token seen in exactly
one frame is present, static, at all 51 steps; other tokens are present only between their first and last
sample times (inclusive). Size and type come from the first appearance; static types get velocity 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Sequence

import numpy as np

from ..common.geometry import wrap_angle
from .metric_scene import AGENT_TYPES, NUM_OBS_STEPS, OBJECT_TYPES, TrackedObjects


@dataclass
class GlobalBox:
    """One annotated object at one frame, global frame: box CENTER pose, size, global velocity."""

    token: str
    type: str
    x: float
    y: float
    heading: float
    length: float
    width: float
    height: float
    vx: float = 0.0
    vy: float = 0.0


def _interp_linear(knots_t: np.ndarray, values: np.ndarray, q: np.ndarray) -> np.ndarray:
    """scipy ``interp1d`` linear rule: bracket searchsorted-left clipped to [1, n-1], slope*(q-t_lo)+v_lo."""
    n = len(knots_t)
    j = np.clip(np.searchsorted(knots_t, q, side="left"), 1, n - 1)
    lo, hi = j - 1, j
    t_lo, t_hi = knots_t[lo], knots_t[hi]
    v_lo, v_hi = values[lo], values[hi]
    slope = (v_hi - v_lo) / (t_hi - t_lo)[..., None] if values.ndim > 1 else (v_hi - v_lo) / (t_hi - t_lo)
    dq = (q - t_lo)[..., None] if values.ndim > 1 else (q - t_lo)
    return slope * dq + v_lo


def interpolate_observation(frames: Sequence[Sequence[GlobalBox]], frame_times_s: Sequence[float]) -> TrackedObjects:
    """Build the 51-step 10 Hz TrackedObjects from annotation frames at ``frame_times_s`` (relative seconds,
    normally 0, 0.5, ..., 5.0)."""
    frame_times_s = np.asarray(frame_times_s, dtype=np.float64)
    if len(frames) != len(frame_times_s):
        raise ValueError(f"frames: {len(frames)} frames but {len(frame_times_s)} frame times")
    order: List[str] = []
    samples: Dict[str, List] = {}
    first: Dict[str, GlobalBox] = {}
    for t, boxes in zip(frame_times_s, frames):
        for b in boxes:
            if b.type not in OBJECT_TYPES:
                raise ValueError(f"tracked object '{b.token}': unknown type '{b.type}'")
            if b.token not in samples:
                order.append(b.token)
                samples[b.token] = []
                first[b.token] = b
            is_agent = first[b.token].type in AGENT_TYPES
            samples[b.token].append((t, b.x, b.y, b.heading, b.vx if is_agent else 0.0, b.vy if is_agent else 0.0))
    grid = np.arange(NUM_OBS_STEPS, dtype=np.float64) * 0.1
    O = len(order)
    present = np.zeros((O, NUM_OBS_STEPS), dtype=bool)
    poses = np.zeros((O, NUM_OBS_STEPS, 3))
    vels = np.zeros((O, NUM_OBS_STEPS, 2))
    sizes = np.zeros((O, 3))
    types: List[str] = []
    for i, tok in enumerate(order):
        s = np.asarray(samples[tok], dtype=np.float64)
        f = first[tok]
        types.append(f.type)
        sizes[i] = (f.length, f.width, f.height)
        if len(s) == 1:
            present[i] = True
            poses[i] = s[0, 1:4]
            vels[i] = s[0, 4:6]
            continue
        s[:, 3] = np.unwrap(s[:, 3])
        mask = (grid >= s[0, 0]) & (grid <= s[-1, 0])
        q = grid[mask]
        vals = _interp_linear(s[:, 0], s[:, 1:6], q)
        present[i, mask] = True
        poses[i, mask, 0] = vals[:, 0]
        poses[i, mask, 1] = vals[:, 1]
        poses[i, mask, 2] = wrap_angle(vals[:, 2])
        vels[i, mask] = vals[:, 3:5]
    return TrackedObjects(order, types, present, poses, vels, sizes)
