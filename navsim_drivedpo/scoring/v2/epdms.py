"""NAVSIM v2.2's extended PDM score (EPDMS) of N candidates, vectorized (docs/pdms_v2.md).

One-stage, non-reactive traffic (NAVSIM's ``LogReplayTrafficAgents``): every candidate is scored as NAVSIM's
``pdm_score`` scores it alone, in a two-proposal batch with the PDM-Closed reference, with the human-agent
filter (``PDMScorerConfig.human_penalty_filter = True``, original frames only) and, when the scene carries
the previous frame's simulated states, the two-frame extended comfort that the one-stage script adds in
``compute_final_scores``. The simulation, ego areas, NC, TTC machinery and raw progress are the v1.1 ones
(scoring/pdm_scorer.py, collisions.py); v2 differs in:

* the observation: objects whose box touches the ego box at t = 0 are removed for all steps (log replay),
  and it ends at 4.0 s (41 steps), so TTC looks at t = 0..3.1 s only;
* DDC ignores steps whose box centre lies inside an INTERSECTION, and is multiplicative;
* TLC (red-light lane connectors on the route, 2 Hz states held for 0.5 s), LK, HC (v2.2 comfort on the ego
  history followed by the candidate), EC;
* EP = clip(raw / max(adj_ref, adj), 0, 1) when that maximum exceeds 5 m, else 1 (adj = raw x the product
  of the four multiplicative metrics); no zeroing of EP when a multiplier is 0;
* EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC [+ 2 EC]) / (14 [+ 2]).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Tuple, Dict, List, Optional

import numpy as np
import shapely

from ...scenes.metric_scene import MetricScene
from ...simulation.backend import Stage
from ...simulation.trajectory_interpolation import candidates_to_global_states
from ..collisions import COLLISIONS, EGO_RADIUS, no_at_fault_collisions, time_to_collision
from ..ego_areas import ego_areas
from ..motion import MOTION
from ..pdm_scorer import driving_direction_compliance
from ..metric_sets import V2 as _V2
from ..scene_context import ScoringContext
from ..scorer import MAX_CHUNK, Call, ChunkedScorer, Filtered, validate_candidates  # noqa: F401
from .version import METRIC_SET, SCORER_VERSION
from .comfort_v2 import history_comfortable, two_frame_extended_comfort
from .context_v2 import (  # noqa: F401 (the per-scene preparation, re-exported for the reactive scorer and callers)
    HISTORY_STEP_US,
    NUM_STEPS,
    TL_HOLD,
    V2Context,
    ego_box_at_start,
    history_states,
    log_replay_scene,
    red_light_steps,
)

TTC_LAST_STEP = 31  # num_poses - max(TTC offsets) = 40 - 9
PROGRESS_THRESHOLD = 5.0
LK_DEVIATION = 0.5  # m (strict >)
LK_STEPS = int(np.ceil(2.0 / 0.1))  # 20 consecutive (non-intersection) steps
LK_AMBIGUOUS = 1e-9  # m: compiled distances this close to the limit are re-decided by shapely

#: metrics the human-agent filter may reset to 1 (every PDMResults column but the aggregates)
FILTERED = _V2.names
PER_PROPOSAL = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "progress_raw")


@dataclass
class EPDMScores:
    """Per-candidate v2.2 results (N,), float64, NAVSIM v2 ``PDMResults`` semantics after the human filter.

    nc {0, .5, 1}, dac {0, 1}, ddc {0, .5, 1}, tlc {0, 1}: multiplicative; ep [0, 1], ttc, lk, hc, ec {0, 1}
    weighted (ec NaN when there is no previous frame); score: EPDMS (NAVSIM's ``score`` column);
    progress_raw [m]. ``unfiltered``: the metrics before the human filter; ``human``, ``reference``: the
    human trajectory's and the reference's own metrics; ``filtered``: the metric names the filter reset.
    """

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    tlc: np.ndarray
    ep: np.ndarray
    ttc: np.ndarray
    lk: np.ndarray
    hc: np.ndarray
    ec: np.ndarray
    score: np.ndarray
    progress_raw: np.ndarray
    unfiltered: Dict[str, np.ndarray] = field(default_factory=dict)
    human: Dict[str, float] = field(default_factory=dict)
    reference: Dict[str, float] = field(default_factory=dict)
    filtered: List[str] = field(default_factory=list)
    states: Optional[np.ndarray] = None
    seconds: float = 0.0

    def as_dict(self) -> Dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec", "score")}


# ---------------------------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------------------------


def _in_intersection(ctx: ScoringContext, pts: np.ndarray, backend: str = "numpy") -> np.ndarray:
    """(..., 2) points strictly inside some INTERSECTION polygon (``PDMDrivableMap.is_in_layer``); backend
    "numba" with the scene's raster: its exact ``contains_xy`` bits."""
    flat = pts.reshape(-1, 2)
    return MAP_V2(backend).in_intersection(ctx, flat).reshape(pts.shape[:-1])


def _in_intersection_shapely(ctx: ScoringContext, flat: np.ndarray) -> np.ndarray:
    out = np.zeros(len(flat), dtype=bool)
    for i in ctx.intersection_idx:
        out |= shapely.contains_xy(ctx.polygons[i], flat[:, 0], flat[:, 1])
    return out


def _in_intersection_compiled(ctx: ScoringContext, flat: np.ndarray) -> np.ndarray:
    """:func:`_in_intersection_shapely` from the scene's raster when it has one (its exact ``contains_xy`` bits)."""
    if ctx.raster is None or not len(ctx.intersection_idx) or not len(flat):
        return _in_intersection_shapely(ctx, flat)
    words = ctx.raster.membership(np.ascontiguousarray(flat[:, 0]), np.ascontiguousarray(flat[:, 1]), "numba")
    out = np.zeros(len(flat), dtype=bool)
    for i in ctx.intersection_idx:
        out |= _bit(words, i)
    return out


def _bit(words: np.ndarray, i: int) -> np.ndarray:
    """(M,) bool: bit ``i`` of (M, W) uint64 membership bitmasks."""
    return ((words[:, i // 64] >> np.uint64(i % 64)) & np.uint64(1)).astype(bool)


TLC_BLOCK = 5  # steps tested together (proposals that already failed are dropped between blocks)
TLC_SEPARATION = 1e-6  # m: a box this far from a red polygon's convex hull (on some axis) cannot touch it


def _hull_axes(poly) -> Optional[tuple]:
    """The convex hull of ``poly`` for :func:`_boxes_separated`: an origin (the hull's first vertex), the hull's
    vertices relative to it, its edge normals, the hull's projections on them and the normals' lengths; None
    for a degenerate hull."""
    hull = shapely.convex_hull(poly)
    if not isinstance(hull, shapely.Polygon) or hull.is_empty:
        return None
    xy = np.asarray(hull.exterior.coords)[:-1]
    o = xy[0].copy()
    rel = xy - o
    edge = np.roll(rel, -1, axis=0) - rel
    normals = np.stack([-edge[:, 1], edge[:, 0]], axis=1)
    proj = rel @ normals.T  # (V, K)
    return float(o[0]), float(o[1]), rel, normals, proj.min(axis=0), proj.max(axis=0), np.hypot(*normals.T)


def _boxes_separated(quads: np.ndarray, axes: tuple, backend: str) -> np.ndarray:
    """(N,) bool: box ``quads[i]`` (4, 2) provably disjoint from the polygon of ``axes`` (:func:`_hull_axes`),
    by a separating axis (numba: the hull's edge normals and the box's; numpy: the hull's) with a gap above
    TLC_SEPARATION (far above the rounding of these dot products, so
    shapely's exact ``intersects`` says False for every such pair)."""
    return MAP_V2(backend).boxes_separated(quads, axes)


def _boxes_separated_numpy(quads: np.ndarray, axes: tuple) -> np.ndarray:
    """:func:`_boxes_separated` by the hull's edge normals only (one matrix product; the quad's own axes cost more
    than they save)."""
    ox, oy, rel, normals, nmin, nmax, nl = axes
    pq = (quads - np.array([ox, oy])) @ normals.T  # (N, 4, K)
    m = TLC_SEPARATION * nl
    return ((pq.min(axis=1) > nmax + m) | (pq.max(axis=1) < nmin - m)).any(axis=1)


def _boxes_separated_compiled(quads: np.ndarray, axes: tuple) -> np.ndarray:
    """:func:`_boxes_separated` by the hull's edge normals and the box's (:func:`.kernels_v2.boxes_separated`)."""
    from .kernels_v2 import boxes_separated

    ox, oy, rel, normals, nmin, nmax, nl = axes
    return boxes_separated(
        np.ascontiguousarray(quads),
        ox,
        oy,
        np.ascontiguousarray(rel[:, 0]),
        np.ascontiguousarray(rel[:, 1]),
        np.ascontiguousarray(normals[:, 0]),
        np.ascontiguousarray(normals[:, 1]),
        nl,
        nmin,
        nmax,
        TLC_SEPARATION,
    )


def _tlc_near_numpy(coords: np.ndarray, alive: np.ndarray, st: np.ndarray, b: np.ndarray, r: float, axes):
    """The (proposal, step) pairs of proposals ``alive`` at steps ``st`` whose box may touch the red polygon
    (bounds ``b``, hull ``axes`` or None): a bounding-circle test against the polygon's box, the box's own bounds,
    and no separating axis with a gap of TLC_SEPARATION. Returns (p, t, quads (K, 4, 2))."""
    cen = coords[alive[:, None], st[None, :], 4]  # (A, S, 2), gathers only those steps
    cx, cy = cen[..., 0], cen[..., 1]
    near = (cx >= b[0] - r) & (cx <= b[2] + r) & (cy >= b[1] - r) & (cy <= b[3] + r)
    pi, ti = np.nonzero(near)
    p, t = alive[pi], st[ti]
    quads = coords[p, t, :4]
    if len(p) == 0:
        return p, t, quads
    lo_, hi_ = quads.min(axis=1), quads.max(axis=1)  # the box's own bounds: disjoint ones cannot touch
    keep = (lo_[:, 0] <= b[2]) & (hi_[:, 0] >= b[0]) & (lo_[:, 1] <= b[3]) & (hi_[:, 1] >= b[1])
    if axes is not None and keep.any():
        keep[keep] = ~_boxes_separated_numpy(quads[keep], axes)
    if not keep.all():
        p, t, quads = p[keep], t[keep], quads[keep]
    return p, t, quads


def _tlc_near_compiled(coords: np.ndarray, alive: np.ndarray, st: np.ndarray, b: np.ndarray, r: float, axes):
    """:func:`_tlc_near_numpy`'s three filters compiled, one pass without temporaries
    (:func:`.kernels_v2.tlc_pairs`; with the box's own axes as well); without a hull, the numpy filters (the
    bounds alone)."""
    if axes is None:
        return _tlc_near_numpy(coords, alive, st, b, r, None)
    from .kernels_v2 import tlc_pairs

    hull_xy = (np.ascontiguousarray(axes[2][:, 0]), np.ascontiguousarray(axes[2][:, 1]))
    hull_xy += (np.ascontiguousarray(axes[3][:, 0]), np.ascontiguousarray(axes[3][:, 1]))
    p, t = tlc_pairs(coords, alive, st, b, r, *axes[:2], *hull_xy, axes[6], *axes[4:6], TLC_SEPARATION)
    return p, t, coords[p, t, :4]


def _corners_inside_shapely(ctx: ScoringContext, i: int, quads: np.ndarray) -> np.ndarray:
    """(K,) bool: some corner of box ``quads[k]`` (4, 2) strictly inside map polygon ``i``."""
    qx, qy = quads[..., 0].ravel(), quads[..., 1].ravel()
    return shapely.contains_xy(ctx.polygons[i], qx, qy).reshape(-1, 4).any(axis=1)


def _corners_inside_compiled(ctx: ScoringContext, i: int, quads: np.ndarray) -> np.ndarray:
    """:func:`_corners_inside_shapely` from the scene's raster when it has one (exact ``contains_xy`` bits)."""
    if ctx.raster is None:
        return _corners_inside_shapely(ctx, i, quads)
    qx, qy = quads[..., 0].ravel(), quads[..., 1].ravel()
    return _bit(ctx.raster.membership(qx, qy, backend="numba"), i).reshape(-1, 4).any(axis=1)


def _tlc(v2ctx: V2Context, coords: np.ndarray, backend: str = "numpy") -> np.ndarray:
    """(P,) TLC: 0 once the ego box intersects (touching counts) a red-light polygon of the same step.

    In blocks of steps, for the proposals still compliant: a bounding-circle test against the polygon's box,
    a separating axis between the box and the polygon's convex hull with a gap of TLC_SEPARATION (no hit),
    then a box corner strictly inside the polygon decides a hit; the remaining pairs go to shapely
    ``intersects``. Only whether some step hits matters, so the order of the tests does not."""
    ops = MAP_V2(backend)
    tlc = np.ones(coords.shape[0])
    r = EGO_RADIUS + 1e-6
    for i, steps in v2ctx.red.items():
        poly = v2ctx.ctx.polygons[i]
        b = v2ctx.ctx.poly_bounds[i]
        axes = _hull_axes(poly) if TLC_SEPARATION > 0 else None
        for lo in range(0, len(steps), TLC_BLOCK):
            alive = np.flatnonzero(tlc > 0.0)
            if len(alive) == 0:
                return tlc
            p, t, quads = ops.tlc_near(coords, alive, steps[lo : lo + TLC_BLOCK], b, r, axes)
            if len(p) == 0:
                continue
            inside = ops.corners_inside(v2ctx.ctx, i, quads)
            hit = inside.copy()
            rest = np.flatnonzero(~inside & ~np.isin(p, p[inside]))  # proposals without a certain hit yet
            if len(rest):
                ring = quads[rest]
                hit[rest] = shapely.intersects(poly, shapely.polygons(np.concatenate([ring, ring[:, :1]], axis=1)))
            tlc[p[hit]] = 0.0
    return tlc


def _lane_exceed(ctx: ScoringContext, centers: np.ndarray, backend: str) -> np.ndarray:
    """(P, T) distance of the box centre to the centreline > 0.5 m, decided as shapely's ``distance``."""
    P, T = centers.shape[:2]
    return MAP_V2(backend).lane_exceed(ctx, centers.reshape(-1, 2)).reshape(P, T)


def _lane_exceed_shapely(ctx: ScoringContext, pts: np.ndarray) -> np.ndarray:
    return shapely.distance(shapely.points(pts), ctx.centerline) > LK_DEVIATION


def _lk_segment_grid(ctx: ScoringContext):
    """The centreline's vertices (x, y) and its segment grid (:func:`.kernels_v2.segment_grid`), built once per
    context."""
    from .kernels_v2 import segment_grid

    line = ctx.centerline_xy
    lx, ly = np.ascontiguousarray(line[:, 0]), np.ascontiguousarray(line[:, 1])
    return lx, ly, ctx.cached("lk_segment_grid", lambda: segment_grid(lx, ly, LK_DEVIATION + LK_AMBIGUOUS))


def _lane_exceed_compiled(ctx: ScoringContext, pts: np.ndarray) -> np.ndarray:
    """:func:`_lane_exceed_shapely` by the compiled distance test, distances within LK_AMBIGUOUS of the limit by
    shapely."""
    from .kernels_v2 import lane_deviation_flags_grid

    lx, ly, grid = _lk_segment_grid(ctx)
    x, y = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
    flags = lane_deviation_flags_grid(x, y, lx, ly, LK_DEVIATION, LK_AMBIGUOUS, *grid)
    exceed = flags == 1
    amb = np.flatnonzero(flags == 2)
    if len(amb):
        exceed[amb] = _lane_exceed_shapely(ctx, pts[amb])
    return exceed


def _lane_keeping(ctx: ScoringContext, centers: np.ndarray, in_inter: np.ndarray, backend: str = "numpy") -> np.ndarray:
    """(P,) LK {0, 1}: 0 where the box centre ``centers`` (P, T, 2) is more than LK_DEVIATION from the centreline
    for LK_STEPS consecutive steps outside intersections (``in_inter`` (P, T))."""
    return MAP_V2(backend).lane_keeping(ctx, centers, in_inter)


def _lane_keeping_numpy(ctx: ScoringContext, centers: np.ndarray, in_inter: np.ndarray) -> np.ndarray:
    P, T = centers.shape[:2]
    exceed = _lane_exceed_shapely(ctx, centers.reshape(-1, 2)).reshape(P, T)
    count = np.zeros(P, dtype=np.int64)
    fail = np.zeros(P, dtype=bool)
    for t in range(T):
        active = ~in_inter[:, t]
        count = np.where(active, np.where(exceed[:, t], count + 1, 0), count)
        fail |= count >= LK_STEPS
    return np.where(fail, 0.0, 1.0)


def _lane_keeping_compiled(ctx: ScoringContext, centers: np.ndarray, in_inter: np.ndarray) -> np.ndarray:
    """:func:`_lane_keeping_numpy` compiled, row by row, stopping once a row is decided; undecided rows by numpy."""
    if not len(centers):
        return _lane_keeping_numpy(ctx, centers, in_inter)
    from .kernels_v2 import lane_keeping_status

    lx, ly, grid = _lk_segment_grid(ctx)
    st = lane_keeping_status(
        centers, np.ascontiguousarray(in_inter), LK_STEPS, lx, ly, LK_DEVIATION, LK_AMBIGUOUS, *grid
    )
    lk = (st != 0).astype(np.float64)
    unsure = np.flatnonzero(st == 2)
    if len(unsure):
        lk[unsure] = _lane_keeping_numpy(ctx, centers[unsure], in_inter[unsure])
    return lk


class _NumpyMapV2:
    """v2's map metrics in numpy and shapely (the reference)."""

    in_intersection = staticmethod(_in_intersection_shapely)
    boxes_separated = staticmethod(_boxes_separated_numpy)
    tlc_near = staticmethod(_tlc_near_numpy)
    corners_inside = staticmethod(_corners_inside_shapely)
    lane_exceed = staticmethod(_lane_exceed_shapely)
    lane_keeping = staticmethod(_lane_keeping_numpy)


class _CompiledMapV2:
    """The same metrics by the compiled kernels (:mod:`.kernels_v2`) and the scene's raster, the same answers."""

    in_intersection = staticmethod(_in_intersection_compiled)
    boxes_separated = staticmethod(_boxes_separated_compiled)
    tlc_near = staticmethod(_tlc_near_compiled)
    corners_inside = staticmethod(_corners_inside_compiled)
    lane_exceed = staticmethod(_lane_exceed_compiled)
    lane_keeping = staticmethod(_lane_keeping_compiled)


#: v2's intersection test, TLC filters and lane keeping, numpy and compiled
MAP_V2 = Stage("v2 map metrics", numpy=_NumpyMapV2, numba=_CompiledMapV2)


def _history_comfort(history: Optional[np.ndarray], states: np.ndarray, backend: str = "numpy") -> np.ndarray:
    if history is None:
        return np.ones(len(states))
    return history_comfortable(history, states, backend).astype(np.float64)


def proposal_metrics_v2(
    v2ctx: V2Context, global_poses: np.ndarray, backend: str, with_history: bool = True
) -> Dict[str, np.ndarray]:
    """Simulate (P, 41, 3) global reference poses and compute the per-proposal v2.2 metrics (all but EP)."""
    ctx = v2ctx.ctx
    states, coords, (cos, sin) = MOTION(backend).simulate_boxes(global_poses, ctx.start_state)
    multiple, non_drivable, oncoming = ego_areas(ctx, coords, backend)
    n = TTC_LAST_STEP + 1
    nc_contacts = ttc_contacts = None
    paired = COLLISIONS(backend).nc_ttc_contacts(ctx, states, coords, cos, sin) if len(ctx.objects.tokens) else None
    if paired is not None:
        # one compiled pass for both metrics, as v1.1's, over all 41 steps: it lists the first contact t of every
        # (candidate, TTC offset, object), so its contacts at t <= TTC_LAST_STEP are exactly those of a search over
        # the first 32 steps (and the search compiled for full arrays serves both metrics and both metric sets)
        nc_contacts, (p, t, o, si) = paired
        keep = t < n
        ttc_contacts = (p[keep], t[keep], o[keep], si[keep])
    nc = no_at_fault_collisions(ctx, states, coords, multiple, non_drivable, backend, (cos, sin), nc_contacts)
    dac = np.where(non_drivable.any(axis=-1), 0.0, 1.0)
    in_inter = _in_intersection(ctx, coords[:, :, 4], backend)
    # v1.1's DDC with intersection steps not counted
    ddc = driving_direction_compliance(coords, oncoming & ~in_inter, backend)
    # views of the first 32 steps, no copies
    trig = (cos[:, :n], sin[:, :n])
    ttc = time_to_collision(
        ctx, states[:, :n], coords[:, :n], multiple[:, :n], non_drivable[:, :n], backend, trig, ttc_contacts
    )
    return {
        "nc": nc,
        "dac": dac,
        "ddc": ddc,
        "tlc": _tlc(v2ctx, coords, backend),
        "ttc": ttc,
        "lk": _lane_keeping(ctx, coords[:, :, 4], in_inter, backend),
        "hc": _history_comfort(v2ctx.history if with_history else None, states, backend),
        "progress_raw": ctx.progress(coords, backend),
        "states": states,
    }


def multiplier_product(m: Dict[str, np.ndarray]) -> np.ndarray:
    """NC * DAC * TLC * DDC in NAVSIM's MultiMetricIndex order (exact for values in {0, 0.5, 1})."""
    return ((m["nc"] * m["dac"]) * m["tlc"]) * m["ddc"]


def normalise_progress_v2(raw: np.ndarray, mult: np.ndarray, raw_ref: float, mult_ref: float) -> np.ndarray:
    """v2.2 ``_aggregate_pdm_scores``: EP of each candidate in its batch with the reference."""
    mx = np.maximum(raw_ref * mult_ref, raw * mult)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mx > PROGRESS_THRESHOLD, np.clip(raw / mx, 0.0, 1.0), 1.0)


def previous_frame(
    scene: MetricScene, previous_states: Optional[np.ndarray] = None, previous_time_us: Optional[int] = None
) -> Tuple[Optional[np.ndarray], Optional[int]]:
    """(previous frame's simulated states (41, 11), EC step gap) for the two-frame extended comfort: the given
    ``previous_states`` / ``previous_time_us``, else the scene's v2 block, else (None, None) (EC left out). The gap is
    NAVSIM's round((start time - previous start time) / 0.1 s)."""
    v2 = scene.v2
    if previous_states is not None:
        if previous_time_us is None:
            raise ValueError("previous_states needs previous_time_us")
        prev_states, prev_us = np.asarray(previous_states, dtype=np.float64), int(previous_time_us)
        if prev_states.shape != (NUM_STEPS, 11):
            raise ValueError(f"previous_states: expected shape (41, 11), got {prev_states.shape}")
    elif v2 is not None and v2.has_previous:
        prev_states, prev_us = v2.previous_states, int(v2.previous_time_us)
    else:
        return None, None
    start_us = int(scene.ego.time_us)
    return prev_states, round((start_us * 1e-6 - prev_us * 1e-6) / 0.1)


def human_filter_applies(scene: MetricScene, human_filter: bool = True) -> bool:
    """Whether NAVSIM v2.2's ``pdm_score`` runs the human-agent filter on ``scene``: with ``human_penalty_filter``
    on every ORIGINAL frame (``scene_type``), never on synthetic ones. NAVSIM then needs the human trajectory and
    fails without it; so does this (ValueError naming the field). A scene without a ``navsim_v2`` block (a v1.1
    scene scored with v2) has no frame type and no human trajectory of its own: no filter, as documented in
    docs/pdms_v2.md §13."""
    v2 = scene.v2
    if not human_filter or v2 is None or v2.synthetic:
        return False
    if v2.human_trajectory is None:
        raise ValueError(
            f"scene {scene.token}: field 'navsim_v2.human_trajectory': missing on an original frame; NAVSIM v2.2's "
            "human-agent filter scores it there (its pdm_score fails without it): add it, mark the frame "
            "'synthetic', or score with human_filter=False"
        )
    return True


def apply_human_filter(m: Dict[str, np.ndarray], hm: Dict[str, np.ndarray]) -> Tuple[Dict[str, float], List[str]]:
    """NAVSIM v2.2's human-agent filter (docs/pdms_v2.md §9), in place on the candidates' metrics ``m``: every
    metric the human trajectory scores 0 on (``hm``: its own metrics, scored alone with no past trajectory; EP
    normalised within that batch of one) is set to 1 for every candidate. Returns (the human's metrics and raw
    progress, the names of the metrics reset)."""
    hm["ep"] = normalise_progress_v2(hm["progress_raw"], multiplier_product(hm), 0.0, 0.0)  # the human alone
    human = {k: float(hm[k][0]) for k in FILTERED + ("progress_raw",)}
    filtered: List[str] = []
    for k in FILTERED:
        if human[k] == 0.0:
            m[k] = np.ones_like(m[k])
            filtered.append(k)
    return human, filtered


def final_scores(
    m: Dict[str, np.ndarray],
    ec: Optional[np.ndarray],
    unfiltered: Dict[str, np.ndarray],
    human: Dict[str, float],
    reference: Dict[str, float],
    filtered: List[str],
    states: Optional[np.ndarray],
    t0: float,
) -> EPDMScores:
    """The :class:`EPDMScores` of filtered per-candidate metrics ``m`` (and EC, None without a previous frame):
    the final EPDMS (:func:`epdms`) and the bookkeeping, as both scorers (log replay, reactive) return it."""
    n = len(m["ep"])
    return EPDMScores(
        m["nc"],
        m["dac"],
        m["ddc"],
        m["tlc"],
        m["ep"],
        m["ttc"],
        m["lk"],
        m["hc"],
        np.full(n, np.nan) if ec is None else ec,
        epdms(m, ec),
        m["progress_raw"],
        unfiltered,
        human,
        reference,
        filtered,
        states,
        time.perf_counter() - t0,
    )


def epdms(metrics: Dict[str, np.ndarray], ec: Optional[np.ndarray]) -> np.ndarray:
    """NAVSIM v2.2 ``compute_final_scores``: the product of the multipliers times the weighted mean of EP, TTC,
    LK, HC and EC (EC and its weight left out where EC is NaN / absent): the metric set's score (``V2.score``)."""
    return _V2.score({**metrics, "ec": ec})


class EPDMScorer(ChunkedScorer):
    """NAVSIM v2.2 EPDMS, one stage, non-reactive log replay (:class:`..scorer.Scorer`). Context:
    :class:`V2Context`. Options: ``human_filter`` (default True: NAVSIM's ``human_penalty_filter``),
    ``previous_states`` (41, 11) and ``previous_time_us``: the previous frame's simulated states for EC,
    overriding ``scene.v2``'s (e.g. the states of the trajectory an agent actually chose there)."""

    metric_set = METRIC_SET
    version = SCORER_VERSION
    per_proposal = PER_PROPOSAL
    options = ("human_filter", "previous_states", "previous_time_us")

    def prepare(self, scene: MetricScene, **options) -> V2Context:
        return V2Context.build(scene)

    def begin(self, call: Call, ctx: V2Context) -> None:
        o = call.options
        call.data["previous"] = previous_frame(call.scene, o.get("previous_states"), o.get("previous_time_us"))

    def reference(self, call: Call, ctx: V2Context) -> Dict[str, np.ndarray]:
        return proposal_metrics_v2(ctx, ctx.ctx.reference_poses[None], call.backend)

    def chunk(self, call: Call, ctx: V2Context, candidates: np.ndarray) -> Dict[str, np.ndarray]:
        rear, start_us = call.scene.ego.rear_axle, int(call.scene.ego.time_us)
        poses = candidates_to_global_states(candidates, call.interval_s, rear, start_us, call.backend)
        part = proposal_metrics_v2(ctx, poses, call.backend)
        prev_states, ec_gap = call.data["previous"]
        if ec_gap is not None:
            part["ec"] = two_frame_extended_comfort(part["states"], prev_states, ec_gap, call.backend)
        if not call.return_states:
            del part["states"]
        return part

    def ep(self, call: Call, m: Dict[str, np.ndarray], ref: Dict[str, np.ndarray]) -> np.ndarray:
        raw_ref, mult_ref = float(ref["progress_raw"][0]), float(multiplier_product(ref)[0])
        return normalise_progress_v2(m["progress_raw"], multiplier_product(m), raw_ref, mult_ref)

    def filter(self, call: Call, ctx: V2Context, m: Dict[str, np.ndarray]) -> Filtered:
        out = Filtered({k: m[k].copy() for k in FILTERED})
        scene = call.scene
        if human_filter_applies(scene, call.options.get("human_filter", True)):
            rear, start_us = scene.ego.rear_axle, int(scene.ego.time_us)
            hposes = candidates_to_global_states(scene.v2.human_trajectory[None], 0.5, rear, start_us, call.backend)
            hm = self.human_metrics(call, ctx, hposes)
            out.human, out.names = apply_human_filter(m, hm)
        return out

    def human_metrics(self, call: Call, ctx: V2Context, hposes: np.ndarray) -> Dict[str, np.ndarray]:
        """The human trajectory's own metrics (NAVSIM passes no past trajectory here: no history comfort)."""
        return proposal_metrics_v2(ctx, hposes, call.backend, with_history=False)

    def result(self, call: Call, m: Dict[str, np.ndarray], ref: Dict[str, np.ndarray], f: Filtered) -> EPDMScores:
        refd = {k: float(ref[k][0]) for k in PER_PROPOSAL}
        return final_scores(m, m.get("ec"), f.unfiltered, f.human, refd, f.names, m.get("states"), call.t0)


#: the v2 log-replay scorer (it keeps no per-call state: one object serves every scene and thread)
EPDM_SCORER = EPDMScorer()


def score_candidates_v2(
    scene: MetricScene,
    candidates,
    interval_s: float,
    backend: Optional[str] = None,
    context: Optional[V2Context] = None,
    human_filter: bool = True,
    return_states: bool = False,
    previous_states: Optional[np.ndarray] = None,
    previous_time_us: Optional[int] = None,
) -> EPDMScores:
    """NAVSIM v2.2 EPDMS (one stage, non-reactive log replay) of (N, T, 3) ego-frame candidates:
    :meth:`EPDMScorer.score` of :data:`EPDM_SCORER`.

    Equal to NAVSIM v2.2 ``pdm_score`` with ``PDMScorer(PDMScorerConfig(human_penalty_filter=True))`` and
    ``LogReplayTrafficAgents``, per candidate submitted alone, followed by ``compute_final_scores`` (EC from
    ``scene.v2.previous_states`` when the scene has a previous frame). ``human_filter=False`` turns the
    filter off (NAVSIM's ``human_penalty_filter`` None / False). ``previous_states`` (41, 11) and
    ``previous_time_us``: the previous frame's simulated states for EC, overriding ``scene.v2``'s."""
    return EPDM_SCORER.score(
        scene,
        candidates,
        interval_s,
        context=context,
        backend=backend,
        return_states=return_states,
        human_filter=human_filter,
        previous_states=previous_states,
        previous_time_us=previous_time_us,
    )
