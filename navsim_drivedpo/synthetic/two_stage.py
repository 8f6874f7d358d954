"""navhard-style two-stage frames of a synthetic scene (NAVSIM v2.2 ``run_pdm_score.py``, docs/pdms_v2_reactive.md).

For one ORIGINAL scene of the suite (the frame "now" at t = 0, exactly the suite's scene) this builds:

* **previous** (stage one, original): the frame 0.5 s earlier in the same log (t = -0.5 s): same world and
  placement, its own history (-2.0 .. -0.5 s), future, human trajectory, sensors, map, route, PDM-Closed reference
  and ``navsim_v2`` block (with the human trajectory: the human filter applies). Its token is the now scene's
  history frame at -0.5 s (the frames both scenes share keep their tokens, as frames of one log).
* **K second-stage pairs** (stage two, synthetic): now₂ at t = +4.0 s and previous₂ at t = +3.5 s, the end of the
  first stage's 4 s horizon, whose ego is a perturbation of the human: the human's rear-axle pose plus an offset
  (longitudinal dlon, lateral dlat, in the human's frame) and a heading offset dpsi, blended in by a minimum-jerk
  step from 0 at t <= 1.5 s to full at t >= 4.0 s (``world.quintic_blend``), so the ego history of both frames is one
  smooth perturbed motion and previous₂ lies 0.5 s earlier on it. Ego velocities / accelerations are the finite
  differences of that motion, in each frame's ego frame (a heading offset shows as a small lateral velocity).
  dlon ~ U(-3, 3) m, dlat ~ U(-1, 1) m, dpsi ~ U(-0.1, 0.1) rad, deterministic from (seed, index, family, pair);
  a draw whose ego box (0.1 m margin) touches an object or leaves the drivable area between 2.0 and 4.0 s is
  halved (up to 3 times, then no offset). Objects, traffic lights, map and route are the same world's at those
  times; sensors are rendered from the perturbed ego; ``navsim_v2.synthetic = True`` (no human filter); each
  has its own PDM-Closed reference. Their ``human_trajectory`` (a required field) is the perturbed motion's
  continuation, not a demonstration.

The world is built on the extended grid (-2.0 .. 9.0 s, ``world.extended_grid``) from the same draws as the
suite's scene (:func:`navsim_drivedpo.synthetic.generator.accepted_draw`); on the suite's own steps it is checked
bit-identical to the suite's world. Tokens: the previous frame's is a 16-hex frame token of the original log,
the synthetic ones 17 hex digits (NAVSIM's synthetic tokens are 17 long), unique per (original, pair, role).
"""

from __future__ import annotations

import dataclasses
import hashlib
import zlib
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np
import shapely

from ..scenes.io import TWO_STAGE_MAPPING_NAME, SceneRecord
from .families import FAMILIES
from .generator import NUM_HISTORY, accepted_draw, draw_placement, frame_record, frame_token, scene_token
from .world import LocalWorld, box_polygons, ego_polygons, extended_grid, quintic_blend

#: seconds from the original now frame of the previous frame and of the second-stage now₂ / previous₂ frames
PREVIOUS_OFFSET_S = -0.5
STAGE_TWO_NOW_S = 4.0
STAGE_TWO_PREVIOUS_S = 3.5
#: the perturbation blends in from BLEND_START_S to STAGE_TWO_NOW_S
BLEND_START_S = 1.5
#: half-ranges of the uniform perturbation draws: longitudinal [m], lateral [m], heading [rad]
MAX_LONGITUDINAL_M = 3.0
MAX_LATERAL_M = 1.0
MAX_HEADING_RAD = 0.1
#: halvings of a perturbation that collides / leaves the road before it is dropped (no offset)
MAX_HALVINGS = 3
MAPPING_FILE = TWO_STAGE_MAPPING_NAME
MAPPING_KEY = "reactive_all_mapping"


@dataclass
class TwoStageFrame:
    """One extra frame: its record and what the manifest says about it."""

    record: SceneRecord
    role: str  # "previous" (stage one, original) | "now" / "previous" (stage two, synthetic)
    stage: int  # 1 | 2
    frame_type: str  # "original" | "synthetic"
    time_s: float  # offset of its current frame from the original now frame [s]
    pair: Optional[int] = None  # second-stage pair index
    perturbation: Optional[Dict[str, float]] = None  # longitudinal_m, lateral_m, heading_rad (as applied)

    @property
    def token(self) -> str:
        return self.record.token

    def manifest_fields(self, original_token: str) -> Dict[str, Any]:
        d: Dict[str, Any] = {
            "frame_type": self.frame_type,
            "stage": self.stage,
            "role": self.role,
            "original_token": original_token,
            "time_s": self.time_s,
        }
        if self.pair is not None:
            d["pair"] = self.pair
        if self.perturbation is not None:
            d["perturbation"] = dict(self.perturbation)
        return d


@dataclass
class TwoStageBundle:
    """The now record (the suite's scene, with its lane graph), the previous frame and the K pairs (now₂, previous₂)."""

    now: SceneRecord
    previous: TwoStageFrame
    pairs: List[Tuple[TwoStageFrame, TwoStageFrame]]

    def extra_frames(self) -> List[TwoStageFrame]:
        return [self.previous] + [f for pair in self.pairs for f in pair]

    def mapping_entry(self) -> list:
        """``[now, previous, [[now2, previous2], ...]]`` (NAVSIM's ``reactive_all_mapping`` item)."""
        return [self.now.token, self.previous.token, [[a.token, b.token] for a, b in self.pairs]]


def synthetic_token(original: str, pair: int, role: str) -> str:
    """17-hex token of second-stage frame ``role`` ("now" / "previous") of pair ``pair`` of ``original``."""
    return hashlib.sha1(f"drivedpo-two-stage:{original}:{pair}:{role}".encode()).hexdigest()[:17]


def previous_token(original: str) -> str:
    """Token of the previous original frame: the original log's frame at t = -0.5 s (frame 2)."""
    return frame_token(original, 2, {})


def perturb(world: LocalWorld, dlon: float, dlat: float, dpsi: float) -> np.ndarray:
    """(N, 3) local rear-axle poses of the perturbed ego on ``world.grid`` (module docstring)."""
    p = world.ego_poses
    b = quintic_blend(world.grid.t, BLEND_START_S, STAGE_TWO_NOW_S - BLEND_START_S)
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    out = p.copy()
    out[:, 0] += b * (c * dlon - s * dlat)
    out[:, 1] += b * (s * dlon + c * dlat)
    out[:, 2] = np.arctan2(np.sin(p[:, 2] + b * dpsi), np.cos(p[:, 2] + b * dpsi))
    return out


def _drivable(world: LocalWorld):
    polys = [shapely.Polygon(o.exterior) for o in world.map_objects if o.layer in ("ROADBLOCK", "INTERSECTION")]
    return shapely.buffer(shapely.union_all(polys), 1e-6)


def start_is_valid(world: LocalWorld, poses: np.ndarray, drivable, margin: float = 0.1) -> bool:
    """The ego box at ``poses`` between 2.0 and 4.0 s (the history of previous₂ to now₂'s start), inflated by
    ``margin``, touches no object box, and its corners stay on the drivable roadblocks / intersections."""
    g = world.grid
    w = slice(g.i0 + 20, g.i0 + 41)
    ego = shapely.buffer(ego_polygons(poses[w]), margin, join_style="mitre")
    for a in world.actors:
        if (shapely.intersects(ego, box_polygons(a.poses[w], a.size[0], a.size[1])) & a.present[w]).any():
            return False
    corners = shapely.get_coordinates(ego_polygons(poses[w]))
    return bool(np.all(shapely.contains_xy(drivable, corners[:, 0], corners[:, 1])))


def _check_same_world(base: LocalWorld, ext: LocalWorld) -> None:
    """The extended world on the suite's steps must be the suite's world, bit for bit."""
    lo = ext.grid.i0 - base.grid.i0
    sl = slice(lo, lo + base.grid.n)
    same = np.array_equal(ext.grid.t[sl], base.grid.t) and np.array_equal(ext.ego_poses[sl], base.ego_poses)
    same = same and [a.token for a in ext.actors] == [a.token for a in base.actors]
    for a, b in zip(ext.actors, base.actors):
        same = same and np.array_equal(a.poses[sl], b.poses) and np.array_equal(a.present[sl], b.present)
    same = same and ext.red_lane_connectors[sl] == base.red_lane_connectors
    if not same:
        raise RuntimeError(f"{base.family}: the extended-grid world differs from the suite's world on shared steps")


def generate_two_stage(family: str, seed: int, index: int, k: int) -> TwoStageBundle:
    """The two-stage frames of scene ``index`` of ``family`` (suite seed ``seed``), ``k`` >= 1 second-stage pairs
    (deterministic; module docstring)."""
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"--two-stage: the number of second-stage pairs must be a positive integer, got {k!r}")
    now, world, state = accepted_draw(family, seed, index)
    token = scene_token(seed, index, family)
    log_name = f"synthetic-{family}-s{seed}"
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    ext = FAMILIES[family](rng, extended_grid())
    if ext is None:
        raise RuntimeError(f"{family}: the extended-grid replay rejected the suite's accepted draw")
    _check_same_world(world, ext)
    place, t0_us = draw_placement(rng)  # the draws world_to_record made right after the world
    i0 = ext.grid.i0
    prev_tok = previous_token(token)
    prev = frame_record(
        ext,
        prev_tok,
        log_name,
        place,
        t0_us,
        i0 + int(round(PREVIOUS_OFFSET_S * 10)),
        log_base=token,
        log_tokens={3: token, 2: prev_tok},
        extra={"two_stage": {"role": "previous", "stage": 1, "original_token": token, "time_s": PREVIOUS_OFFSET_S}},
    )
    previous = TwoStageFrame(prev, "previous", 1, "original", PREVIOUS_OFFSET_S)
    drivable = _drivable(ext)
    pairs = []
    for j in range(k):
        r = np.random.default_rng([seed, index, 2, zlib.crc32(family.encode()), j])
        d = np.array(
            [
                r.uniform(-MAX_LONGITUDINAL_M, MAX_LONGITUDINAL_M),
                r.uniform(-MAX_LATERAL_M, MAX_LATERAL_M),
                r.uniform(-MAX_HEADING_RAD, MAX_HEADING_RAD),
            ]
        )
        for h in range(MAX_HALVINGS + 2):
            scale = 0.5**h if h <= MAX_HALVINGS else 0.0
            poses = perturb(ext, *(d * scale))
            if scale == 0.0 or start_is_valid(ext, poses, drivable):
                break
        pert = {
            "longitudinal_m": float(d[0] * scale),
            "lateral_m": float(d[1] * scale),
            "heading_rad": float(d[2] * scale),
        }
        pw = dataclasses.replace(ext, ego_poses=poses)
        now2_tok, prev2_tok = synthetic_token(token, j, "now"), synthetic_token(token, j, "previous")
        k_now2 = int(round(STAGE_TWO_NOW_S / 0.5)) + NUM_HISTORY - 1  # 2 Hz frame number on the world's clock
        special = {k_now2: now2_tok, k_now2 - 1: prev2_tok}
        frames = []
        for role, t_s, tok in (("now", STAGE_TWO_NOW_S, now2_tok), ("previous", STAGE_TWO_PREVIOUS_S, prev2_tok)):
            info = {"role": role, "stage": 2, "original_token": token, "time_s": t_s, "pair": j, "perturbation": pert}
            rec = frame_record(
                pw,
                tok,
                log_name,
                place,
                t0_us,
                i0 + int(round(t_s * 10)),
                log_base=f"{token}:two-stage:{j}",
                log_tokens=special,
                synthetic=True,
                extra={"two_stage": info},
            )
            frames.append(TwoStageFrame(rec, role, 2, "synthetic", t_s, j, pert))
        pairs.append((frames[0], frames[1]))
    return TwoStageBundle(now, previous, pairs)


def mapping_yaml(entries: List[list]) -> str:
    """``reactive_all_mapping`` in the layout of NAVSIM's split configs (navhard_two_stage.yaml): every token
    single-quoted (a token of digits would otherwise read back as a number)."""
    lines = [f"{MAPPING_KEY}:"]
    for now, prev, pairs in entries:
        lines += [f"- - '{now}'", f"  - '{prev}'"]
        for j, (a, b) in enumerate(pairs):
            lines += [f"  - - - '{a}'" if j == 0 else f"    - - '{a}'", f"      - '{b}'"]
    return "\n".join(lines) + "\n"


__all__ = [
    "MAPPING_FILE",
    "MAPPING_KEY",
    "TwoStageBundle",
    "TwoStageFrame",
    "generate_two_stage",
    "mapping_yaml",
    "perturb",
    "previous_token",
    "start_is_valid",
    "synthetic_token",
]
