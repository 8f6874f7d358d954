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

from ..scenes.metric_scene import MetricScene
from ..simulation.backend import Stage, resolve_backend
from ..simulation.trajectory_interpolation import global_states_and_trig
from .collisions import COLLISIONS, no_at_fault_collisions, time_to_collision
from .comfort import COMFORT
from .ego_areas import DIRECT_BELOW, ego_areas
from .motion import MOTION
from .metric_sets import V1_1
from . import SCORER_VERSION
from .scene_context import ScoringContext
from .scorer import MAX_CHUNK, Call, ChunkedScorer, StageTimer, validate_candidates  # noqa: F401

PROGRESS_THRESHOLD = 5.0  # m (strict >)
DDC_HORIZON = 10  # steps (1.0 s / 0.1 s)
DDC_COMPLIANCE, DDC_VIOLATION = 2.0, 6.0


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


class _NumpyDDC:
    @staticmethod
    def oncoming_progress_max(coords: np.ndarray, oncoming: np.ndarray, horizon: int) -> np.ndarray:
        """(P,) the largest progress [m] of the box centre on oncoming steps over any window of ``horizon`` + 1
        steps, by NAVSIM's slice sums (same summation order, so threshold decisions match bit for bit)."""
        centers = coords[:, :, 4]
        prog = np.zeros(oncoming.shape)
        prog[:, 1:] = np.linalg.norm(centers[:, 1:] - centers[:, :-1], axis=-1)
        prog[~oncoming] = 0.0
        T = prog.shape[1]
        m = np.zeros(len(prog))
        rows = np.flatnonzero(prog.any(axis=1))  # rows with no oncoming progress have all window sums 0
        if len(rows):
            sub = prog[rows]
            window = np.stack([sub[:, max(0, t - horizon) : t + 1].sum(axis=-1) for t in range(T)], axis=-1)
            m[rows] = window.max(axis=-1)
        return m


class _CompiledDDC:
    @staticmethod
    def oncoming_progress_max(coords: np.ndarray, oncoming: np.ndarray, horizon: int) -> np.ndarray:
        """:meth:`_NumpyDDC.oncoming_progress_max` compiled (:func:`.kernels.oncoming_progress_max`), the same sums."""
        from .kernels import oncoming_progress_max

        return oncoming_progress_max(coords, oncoming, horizon)


#: DDC's window sums, numpy and compiled
DDC = Stage("DDC", numpy=_NumpyDDC, numba=_CompiledDDC)


def driving_direction_compliance(coords: np.ndarray, oncoming: np.ndarray, backend: str = "numpy") -> np.ndarray:
    """(P,) DDC {0, 0.5, 1} of box coordinates ``coords`` (P, T, 5, 2) and the ONCOMING_TRAFFIC area ``oncoming``
    (P, T): the largest progress [m] of the box centre on oncoming steps over any window of DDC_HORIZON + 1
    steps, against DDC_COMPLIANCE / DDC_VIOLATION (NAVSIM's summation order, so thresholds match bit for bit)."""
    m = DDC(backend).oncoming_progress_max(coords, oncoming, DDC_HORIZON)
    return np.where(m < DDC_COMPLIANCE, 1.0, np.where(m < DDC_VIOLATION, 0.5, 0.0))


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
    tick = StageTimer(stage_times)
    states, coords, trig = MOTION(backend).simulate_boxes(global_poses, ctx.start_state, pose_trig)
    tick("simulation + boxes")
    multiple, non_drivable, oncoming = ego_areas(ctx, coords, backend)
    tick("ego areas")
    nc_contacts = ttc_contacts = None
    paired = COLLISIONS(backend).nc_ttc_contacts(ctx, states, coords, *trig) if len(ctx.objects.tokens) else None
    if paired is not None:  # one pass for both metrics (the compiled broad phase)
        nc_contacts, ttc_contacts = paired
        tick("NC + TTC broad phase")
    nc = no_at_fault_collisions(ctx, states, coords, multiple, non_drivable, backend, trig, nc_contacts)
    tick("NC")
    dac = np.where(non_drivable.any(axis=-1), 0.0, 1.0)
    ddc = driving_direction_compliance(coords, oncoming, backend)
    tick("DAC, DDC")
    progress = ctx.progress(coords, backend)
    tick("progress")
    ttc = time_to_collision(ctx, states, coords, multiple, non_drivable, backend, trig, ttc_contacts)
    tick("TTC")
    c = COMFORT(backend).comfort(states)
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
    """PDMS in NAVSIM's summation order (the metric set's score, ``metric_sets.V1_1.score``, with the weight-0 DDC
    term)."""
    return V1_1.score({"nc": nc, "dac": dac, "ep": ep, "ttc": ttc, "c": c, "ddc": ddc})


class PDMScorer(ChunkedScorer):
    """NAVSIM v1.1 PDM score (:class:`.scorer.Scorer`): every candidate in a two-proposal batch with the
    scene's PDM-Closed reference, scored as ``pdm_score`` scores it alone. Context: :class:`ScoringContext`.
    Option ``stage_times``: a dict that receives the CPU seconds per stage (``drivedpo bench score`` prints
    them; the map raster is then built up front as its own stage)."""

    metric_set = "v1.1"
    version = SCORER_VERSION
    per_proposal = ("nc", "dac", "ddc", "ttc", "c", "progress_raw")
    options = ("stage_times",)

    def prepare(self, scene: MetricScene, **options) -> ScoringContext:
        return ScoringContext.build(scene)

    def reference(self, call: Call, ctx: ScoringContext) -> Dict[str, np.ndarray]:
        stage_times = call.options.get("stage_times")
        call.tick("validation, context")
        if stage_times is not None and len(call.candidates) * 41 * 5 >= DIRECT_BELOW and len(ctx.polygons):
            ctx.map_raster(call.backend)  # built on first use otherwise (inside "ego areas")
            call.tick("map raster")
        ref = score_proposals(ctx, ctx.reference_poses[None], backend=call.backend, stage_times=stage_times)
        call.tick.restart()
        return {k: getattr(ref, k) for k in self.per_proposal}

    def chunk(self, call: Call, ctx: ScoringContext, candidates: np.ndarray) -> Dict[str, np.ndarray]:
        scene, backend, stage_times = call.scene, call.backend, call.options.get("stage_times")
        args = (candidates, call.interval_s, scene.ego.rear_axle, int(scene.ego.time_us), backend)
        poses, trig = global_states_and_trig(*args)
        call.tick("stage A (poses -> 41 states)")
        part = score_proposals(ctx, poses, call.return_states, backend, trig, stage_times)
        call.tick.restart()
        out = {k: getattr(part, k) for k in self.per_proposal}
        if call.return_states:
            out["states"] = part.states
        return out

    def ep(self, call: Call, m: Dict[str, np.ndarray], ref: Dict[str, np.ndarray]) -> np.ndarray:
        raw_ref, mult_ref = float(ref["progress_raw"][0]), float(ref["nc"][0] * ref["dac"][0])
        return normalise_progress(m["progress_raw"], m["nc"] * m["dac"], raw_ref, mult_ref)

    def result(self, call: Call, m: Dict[str, np.ndarray], ref: Dict[str, np.ndarray], filtered) -> PDMScores:
        score = aggregate(m["nc"], m["dac"], m["ep"], m["ttc"], m["c"], m["ddc"])
        refd = {k: float(ref[k][0]) for k in ("nc", "dac", "progress_raw", "ttc", "c", "ddc")}
        call.tick("EP, PDMS, results")
        return PDMScores(
            m["nc"],
            m["dac"],
            m["ddc"],
            m["ep"],
            m["ttc"],
            m["c"],
            score,
            m["progress_raw"],
            refd,
            m.get("states"),
            time.perf_counter() - call.t0,
        )


#: the v1.1 scorer (it keeps no per-call state: one object serves every scene and thread)
PDM_SCORER = PDMScorer()


def score_candidates(
    scene: MetricScene,
    candidates,
    interval_s: float,
    return_states: bool = False,
    context: Optional[ScoringContext] = None,
    backend: Optional[str] = None,
    stage_times: Optional[Dict[str, float]] = None,
) -> PDMScores:
    """Score (N, T, 3) ego-frame candidates (x, y, heading of the rear axle, first pose at ``interval_s``):
    :meth:`PDMScorer.score` of :data:`PDM_SCORER`.

    Returns per-candidate arrays equal to NAVSIM v1.1 ``pdm_score`` of each candidate submitted alone
    (Trajectory with TrajectorySampling(num_poses=T, interval_length=interval_s)). ``backend``: "numpy" or
    "numba" (default: numba when installed; $DRIVEDPO_BACKEND overrides), the same results either way.
    ``stage_times``: a dict that receives the CPU seconds per stage.
    """
    options = {} if stage_times is None else {"stage_times": stage_times}
    return PDM_SCORER.score(
        scene, candidates, interval_s, context=context, backend=backend, return_states=return_states, **options
    )
