"""Score N candidate trajectories of one scene exactly as NAVSIM v1.1's ``pdm_score`` scores each alone.

Every candidate is paired with the scene's PDM-Closed reference (docs/pdms.md §1, §13): the reference is
simulated and scored once; per candidate, EP = adj / max(adj_ref, adj) when that maximum exceeds 5 m,
with adj = raw progress x NC x DAC. All other metrics are per candidate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Dict, Optional

import numpy as np
import shapely

from ..scenes.metric_scene import MetricScene
from ..simulation.backend import resolve_backend
from ..simulation.pdm_simulator import simulate, simulate_with_boxes
from ..simulation.trajectory_interpolation import candidates_to_global_states
from .allocator import keep_freed_memory
from .collisions import compiled_nc_ttc_contacts, no_at_fault_collisions, time_to_collision
from .comfort import comfort, comfort_compiled
from .ego_areas import DIRECT_BELOW, ego_areas
from .ego_geometry import ego_coords
from .metrics import WEIGHTS, pdms  # noqa: F401  (WEIGHTS re-exported)
from .scene_context import ScoringContext

PROGRESS_THRESHOLD = 5.0  # m (strict >)
DDC_HORIZON = 10  # steps (1.0 s / 0.1 s)
DDC_COMPLIANCE, DDC_VIOLATION = 2.0, 6.0
MAX_CHUNK = 8192


@dataclass
class ProposalMetrics:
    """Per-proposal metrics before EP normalisation; arrays of shape (P,)."""

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    ttc: np.ndarray
    c: np.ndarray
    progress_raw: np.ndarray
    states: Optional[np.ndarray] = None  # (P, 41, 11)


@dataclass
class PDMScores:
    """Per-candidate results (N,), float64, in NAVSIM ``PDMResults`` semantics.

    nc: no_at_fault_collisions {0, 0.5, 1}; dac: drivable_area_compliance {0, 1}; ddc:
    driving_direction_compliance {0, 0.5, 1} (weight 0); ep: normalised ego_progress [0, 1]; ttc:
    time_to_collision_within_bound {0, 1}; c: comfort {0, 1}; score: PDMS; progress_raw: raw progress [m]
    along the centreline. ``reference`` holds the reference proposal's unnormalised metrics.
    """

    nc: np.ndarray
    dac: np.ndarray
    ddc: np.ndarray
    ep: np.ndarray
    ttc: np.ndarray
    c: np.ndarray
    score: np.ndarray
    progress_raw: np.ndarray
    reference: Dict[str, float] = field(default_factory=dict)
    states: Optional[np.ndarray] = None
    seconds: float = 0.0

    def as_dict(self) -> Dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("nc", "dac", "ddc", "ep", "ttc", "c", "score", "progress_raw")}


def _ddc(coords: np.ndarray, oncoming: np.ndarray, backend: str = "numpy") -> np.ndarray:
    if backend == "numba":
        from .kernels import oncoming_progress_max

        m = oncoming_progress_max(coords, oncoming, DDC_HORIZON)
        return np.where(m < DDC_COMPLIANCE, 1.0, np.where(m < DDC_VIOLATION, 0.5, 0.0))
    centers = coords[:, :, 4]
    prog = np.zeros(oncoming.shape)
    prog[:, 1:] = np.linalg.norm(centers[:, 1:] - centers[:, :-1], axis=-1)
    prog[~oncoming] = 0.0
    T = prog.shape[1]
    m = np.zeros(len(prog))
    rows = np.flatnonzero(prog.any(axis=1))  # rows with no oncoming progress have all window sums 0
    if len(rows):
        sub = prog[rows]
        # same slice sums as NAVSIM (same summation order), so threshold decisions match bit for bit
        window = np.stack([sub[:, max(0, t - DDC_HORIZON) : t + 1].sum(axis=-1) for t in range(T)], axis=-1)
        m[rows] = window.max(axis=-1)
    return np.where(m < DDC_COMPLIANCE, 1.0, np.where(m < DDC_VIOLATION, 0.5, 0.0))


def _progress(ctx: ScoringContext, coords: np.ndarray, backend: str = "numpy") -> np.ndarray:
    first = coords[:, 0, 4]
    if backend == "numba":
        from .kernels import locate_points

        line = ctx.centerline_xy
        end = locate_points(line, np.ascontiguousarray(coords[:, -1, 4, 0]), np.ascontiguousarray(coords[:, -1, 4, 1]))
        if np.all(first == first[0]):
            start = locate_points(line, first[:1, 0].copy(), first[:1, 1].copy())
        else:
            start = locate_points(line, np.ascontiguousarray(first[:, 0]), np.ascontiguousarray(first[:, 1]))
        return np.clip(end - start, 0.0, None)
    if np.all(first == first[0]):  # every proposal starts from the same simulated state
        start = np.full(len(coords), shapely.line_locate_point(ctx.centerline, shapely.Point(first[0])))
    else:
        start = shapely.line_locate_point(ctx.centerline, shapely.points(first))
    end = shapely.line_locate_point(ctx.centerline, shapely.points(coords[:, -1, 4]))
    return np.clip(end - start, 0.0, None)


class _StageTimer:
    """CPU seconds per stage into a dict (``stage_times`` of :func:`score_candidates`); a no-op without one."""

    def __init__(self, times: Optional[Dict[str, float]]):
        self.times = times
        self.t = time.process_time() if times is not None else 0.0

    def __call__(self, stage: str) -> None:
        if self.times is not None:
            now = time.process_time()
            self.times[stage] = self.times.get(stage, 0.0) + now - self.t
            self.t = now


def score_proposals(
    ctx: ScoringContext,
    global_poses: np.ndarray,
    keep_states: bool = False,
    backend: Optional[str] = None,
    pose_trig=None,
    stage_times: Optional[Dict[str, float]] = None,
) -> ProposalMetrics:
    """Simulate and score proposals given as (P, 41, 3) global reference poses. ``backend``: "numpy" (the
    reference) or "numba" (compiled hot loops, the same results); default from :func:`resolve_backend`.
    ``pose_trig`` (numba): (sin, cos) of the reference headings when stage A computed them; ``stage_times``:
    a dict that receives the CPU seconds of each stage (added to what it holds)."""
    backend = resolve_backend(backend)
    tick = _StageTimer(stage_times)
    if backend == "numba":
        states, coords, cos, sin = simulate_with_boxes(global_poses, ctx.start_state, pose_trig)
        trig = (cos, sin)
    else:
        states = simulate(global_poses, ctx.start_state, backend)
        coords, trig = ego_coords(states), None
    tick("simulation + boxes")
    multiple, non_drivable, oncoming = ego_areas(ctx, coords, backend)
    tick("ego areas")
    nc_contacts = ttc_contacts = None
    if backend == "numba" and len(ctx.objects.tokens):
        nc_contacts, ttc_contacts = compiled_nc_ttc_contacts(ctx, states, coords, cos, sin)  # one pass for both
        tick("NC + TTC broad phase")
    nc = no_at_fault_collisions(ctx, states, coords, multiple, non_drivable, backend, trig, nc_contacts)
    tick("NC")
    dac = np.where(non_drivable.any(axis=-1), 0.0, 1.0)
    ddc = _ddc(coords, oncoming, backend)
    tick("DAC, DDC")
    progress = _progress(ctx, coords, backend)
    tick("progress")
    ttc = time_to_collision(ctx, states, coords, multiple, non_drivable, backend, trig, ttc_contacts)
    tick("TTC")
    c = comfort_compiled(states) if backend == "numba" else comfort(states)
    tick("comfort")
    return ProposalMetrics(nc, dac, ddc, ttc, c, progress, states if keep_states else None)


def normalise_progress(raw: np.ndarray, mult: np.ndarray, raw_ref: float, mult_ref: float) -> np.ndarray:
    """EP of each candidate in its two-proposal batch with the reference (NAVSIM ``_aggregate_scores``)."""
    adj = raw * mult
    adj_ref = raw_ref * mult_ref
    mx = np.maximum(adj, adj_ref)
    with np.errstate(invalid="ignore", divide="ignore"):
        ep = np.where(mx > PROGRESS_THRESHOLD, adj / mx, np.where(mult == 0.0, 0.0, 1.0))
    return ep


def aggregate(nc, dac, ep, ttc, c, ddc) -> np.ndarray:
    """PDMS in NAVSIM's summation order (:func:`.metrics.pdms`, with the weight-0 DDC term)."""
    return pdms(nc, dac, ep, ttc, c, ddc=ddc)


def validate_candidates(candidates, interval_s) -> np.ndarray:
    arr = np.asarray(candidates)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"candidates: expected a numeric array, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise ValueError(f"candidates: expected shape (N, T, 3) of (x, y, heading), got {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError("candidates: empty array (N = 0)")
    if arr.shape[1] == 0:
        raise ValueError("candidates: no poses (T = 0)")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"candidates: non-finite value (NaN/inf) at index {tuple(int(i) for i in bad)}")
    if not (isinstance(interval_s, (int, float)) and np.isfinite(interval_s) and interval_s > 0):
        raise ValueError(f"interval_s: must be a positive number of seconds, got {interval_s!r}")
    horizon = arr.shape[1] * float(interval_s)
    if horizon > 5.0 + 1e-9:
        raise ValueError(
            f"candidates: {arr.shape[1]} poses x {interval_s} s = {horizon:.2f} s exceeds the 5 s observation"
        )
    return arr.astype(np.float64)


def score_candidates(
    scene: MetricScene,
    candidates,
    interval_s: float,
    return_states: bool = False,
    context: Optional[ScoringContext] = None,
    backend: Optional[str] = None,
    stage_times: Optional[Dict[str, float]] = None,
) -> PDMScores:
    """Score (N, T, 3) ego-frame candidates (x, y, heading of the rear axle, first pose at ``interval_s``).

    Returns per-candidate arrays equal to NAVSIM v1.1 ``pdm_score`` of each candidate submitted alone
    (Trajectory with TrajectorySampling(num_poses=T, interval_length=interval_s)). ``backend``: "numpy" or
    "numba" (default: numba when installed; $DRIVEDPO_BACKEND overrides), the same results either way.
    ``stage_times``: a dict that receives the CPU seconds per stage (``drivedpo bench score`` prints them; the
    map raster is then built up front as its own stage).
    """
    tick = _StageTimer(stage_times)
    arr = validate_candidates(candidates, interval_s)
    backend = resolve_backend(backend)
    keep_freed_memory()  # per-chunk arrays reuse freed pages instead of page-faulting (allocator.py)
    t0 = time.perf_counter()
    ctx = context if context is not None else ScoringContext.build(scene)
    tick("validation, context")
    if stage_times is not None and len(arr) * 41 * 5 >= DIRECT_BELOW and len(ctx.polygons):
        ctx.map_raster(backend)  # built on first use otherwise (inside "ego areas")
        tick("map raster")
    ref = score_proposals(ctx, ctx.reference_poses[None], backend=backend, stage_times=stage_times)
    tick = _StageTimer(stage_times)
    raw_ref, mult_ref = float(ref.progress_raw[0]), float(ref.nc[0] * ref.dac[0])
    parts = []
    for lo in range(0, len(arr), MAX_CHUNK):
        args = (arr[lo : lo + MAX_CHUNK], float(interval_s), scene.ego.rear_axle, int(scene.ego.time_us), backend)
        if backend == "numba":
            poses, sin, cos = candidates_to_global_states(*args, return_trig=True)
            tick("stage A (poses -> 41 states)")
            parts.append(score_proposals(ctx, poses, return_states, backend, (sin, cos), stage_times))
        else:
            poses = candidates_to_global_states(*args)
            tick("stage A (poses -> 41 states)")
            parts.append(score_proposals(ctx, poses, return_states, backend, stage_times=stage_times))
        tick = _StageTimer(stage_times)
    cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in ("nc", "dac", "ddc", "ttc", "c", "progress_raw")}
    ep = normalise_progress(cat["progress_raw"], cat["nc"] * cat["dac"], raw_ref, mult_ref)
    score = aggregate(cat["nc"], cat["dac"], ep, cat["ttc"], cat["c"], cat["ddc"])
    states = np.concatenate([p.states for p in parts]) if return_states else None
    refd = {
        "nc": float(ref.nc[0]),
        "dac": float(ref.dac[0]),
        "progress_raw": raw_ref,
        "ttc": float(ref.ttc[0]),
        "c": float(ref.c[0]),
        "ddc": float(ref.ddc[0]),
    }
    tick("EP, PDMS, results")
    return PDMScores(
        cat["nc"],
        cat["dac"],
        cat["ddc"],
        ep,
        cat["ttc"],
        cat["c"],
        score,
        cat["progress_raw"],
        refd,
        states,
        time.perf_counter() - t0,
    )
