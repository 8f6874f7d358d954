"""NAVSIM v2.2 EPDMS with REACTIVE IDM traffic (``NavsimIDMTrafficAgents``), per candidate.

What ``pdm_score`` does with the reactive policy (the default of v2.2's two-stage ``run_pdm_score.py``), for
each candidate on its own (docs/pdms_v2_reactive.md):

1. the candidate and the PDM-Closed reference are simulated (LQR + bicycle, as in the log-replay path);
2. the IDM traffic (:mod:`navsim_drivedpo.simulation.traffic_idm`) is run against the CANDIDATE's simulated
   states; its vehicles, the log replay of every other object type and the current frame at step 0 form the
   observation (nothing is removed for touching the ego at t = 0, unlike the log replay);
3. the reference and the candidate are scored as a batch of two against that one observation (EP is
   normalised within the batch);
4. the human-agent filter (original frames) simulates the human trajectory, runs the IDM traffic again
   against the HUMAN's states, and scores the human alone in that world.

Helper-16's v2 metric functions (``epdms.proposal_metrics_v2`` and friends) are reused unchanged: each
candidate gets a ``V2Context`` whose objects are its own reactive observation.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Dict, Optional

import numpy as np

from ...scenes.lane_graph import LaneGraph
from ...scenes.metric_scene import MetricScene
from ...simulation.backend import resolve_backend
from ...simulation.pdm_simulator import simulate
from ...simulation.traffic_idm import (
    IDMConfig,
    LaneMap,
    current_vehicles,
    ego_free_mask,
    reactive_objects,
    simulate_idm,
)
from ...simulation.trajectory_interpolation import candidates_to_global_states
from ..scene_context import ScoringContext
from ..scorer import Call, validate_candidates
from .comfort_v2 import two_frame_extended_comfort
from .epdms import (
    PER_PROPOSAL,
    EPDMScorer,
    EPDMScores,
    V2Context,
    ego_box_at_start,
    final_scores,
    history_states,
    proposal_metrics_v2,
    red_light_steps,
)


class ReactiveWorld:
    """Per-scene data for reactive scoring: the base context (map, reference), the lane map, the vehicles."""

    def __init__(self, scene: MetricScene, lane_graph: LaneGraph, cfg: IDMConfig = IDMConfig()):
        self.scene = scene
        self.cfg = cfg
        self.base = ScoringContext.build(scene)
        self.lane_map = LaneMap(lane_graph, cfg.heading_estimation_distance)
        self.vehicles = current_vehicles(scene.objects)
        self.ego_box = ego_box_at_start(scene)
        self.red = red_light_steps(scene)
        self.history = history_states(scene)

        self._free = None

    def ego_free(self):
        """(V2Context, record) of the IDM world without the ego after the current frame (built once)."""
        if self._free is None:
            rec: dict = {}
            tokens, poses, sizes, vels = self.vehicles
            roll = simulate_idm(tokens, poses, sizes, vels, None, self.ego_box, self.lane_map, self.cfg, rec)
            self._free = (self._context(roll), rec)
        return self._free

    def shared_mask(self, states: np.ndarray) -> np.ndarray:
        """(N,) candidates whose IDM world is the ego-free one (traffic_idm.ego_free_mask), none after a tie."""
        ctx, rec = self.ego_free()
        if rec["tie"]:
            return np.zeros(len(states), dtype=bool)
        return ego_free_mask(states, rec, self.cfg)

    def _context(self, roll) -> V2Context:
        objects = reactive_objects(self.scene.objects, roll)
        ctx = ScoringContext.build(dataclasses.replace(self.scene, objects=objects))
        return V2Context(dataclasses.replace(self.base, objects=ctx.objects), self.red, self.history, [])

    def context_for(self, ego_states: np.ndarray) -> V2Context:
        """The V2Context whose observation is the IDM world driven against ``ego_states`` (41, 11)."""
        tokens, poses, sizes, vels = self.vehicles
        return self._context(
            simulate_idm(tokens, poses, sizes, vels, ego_states, self.ego_box, self.lane_map, self.cfg)
        )


class ReactiveEPDMScorer(EPDMScorer):
    """NAVSIM v2.2 EPDMS with reactive IDM traffic (:class:`..scorer.Scorer`). Context: :class:`ReactiveWorld`
    (``prepare(scene, lane_graph=...)``; :meth:`score` builds it from its ``lane_graph`` option when no context
    is given). Options as :class:`.epdms.EPDMScorer`, plus ``lane_graph`` and ``shortcut`` (default True:
    candidates whose ego never comes near an IDM agent's corridor nor takes an agent beyond the radius share
    the ego-free IDM world, ``ReactiveWorld.shared_mask``, and are scored together in it; False simulates every
    candidate). ``reference`` of the result: (N,) arrays (the reference is scored in each candidate's world).

    The orchestration differs from the chunked one in its middle only (each candidate's own IDM world, EC on
    all states at once); validation, the previous frame, EP, the human filter and the result are the shared
    steps."""

    options = EPDMScorer.options + ("lane_graph", "shortcut")

    def prepare(self, scene: MetricScene, lane_graph: Optional[LaneGraph] = None, **options) -> "ReactiveWorld":
        if lane_graph is None:
            raise ValueError(f"scene {scene.token}: reactive scoring needs the scene's lane graph (lane_graph=)")
        return ReactiveWorld(scene, lane_graph)

    def prepare_options(self, options: Dict) -> Dict:
        return {"lane_graph": options.get("lane_graph")}

    def human_metrics(self, call: Call, w: "ReactiveWorld", hposes: np.ndarray) -> Dict[str, np.ndarray]:
        """The human trajectory scored alone in the IDM world driven against the human's own states."""
        hstates = simulate(hposes, w.base.start_state, call.backend)
        return proposal_metrics_v2(w.context_for(hstates[0]), hposes, call.backend, with_history=False)

    def score(
        self,
        scene: MetricScene,
        candidates,
        interval_s: float,
        *,
        context: Optional["ReactiveWorld"] = None,
        backend: Optional[str] = None,
        return_states: bool = False,
        **options,
    ) -> EPDMScores:
        arr = validate_candidates(candidates, interval_s)
        call = Call(scene, arr, float(interval_s), resolve_backend(backend), bool(return_states), options, None, 0.0)
        self.check_options(call)
        call.t0 = time.perf_counter()
        w = context if context is not None else self.prepare(scene, **self.prepare_options(options))
        self.begin(call, w)
        base, backend = w.base, call.backend
        poses = candidates_to_global_states(arr, call.interval_s, scene.ego.rear_axle, int(scene.ego.time_us), backend)
        states = simulate(poses, base.start_state, backend)
        ref_poses = base.reference_poses[None]
        N = len(arr)
        per: Dict[str, np.ndarray] = {k: np.zeros(N) for k in PER_PROPOSAL + ("ep",)}
        refs: Dict[str, np.ndarray] = {k: np.zeros(N) for k in PER_PROPOSAL}

        def _store(rows: np.ndarray, m: Dict[str, np.ndarray]) -> None:  # m: reference first, then ``rows``
            ref = {k: m[k][:1] for k in PER_PROPOSAL}
            cand = {k: m[k][1:] for k in PER_PROPOSAL}
            ep = self.ep(call, cand, ref)
            for k in PER_PROPOSAL:
                per[k][rows] = cand[k]
                refs[k][rows] = ref[k][0]
            per["ep"][rows] = ep

        shared = w.shared_mask(states) if options.get("shortcut", True) and N else np.zeros(N, dtype=bool)
        rows = np.flatnonzero(shared)
        if len(rows):  # one world for all of them: scored together, the reference once
            ctx, _ = w.ego_free()
            for lo in range(0, len(rows), self.max_chunk):
                part = rows[lo : lo + self.max_chunk]
                _store(part, proposal_metrics_v2(ctx, np.concatenate([ref_poses, poses[part]]), backend))
        for i in np.flatnonzero(~shared):
            m = proposal_metrics_v2(w.context_for(states[i]), np.concatenate([ref_poses, poses[i : i + 1]]), backend)
            _store(np.array([i]), m)
        f = self.filter(call, w, per)
        prev_states, ec_gap = call.data["previous"]
        ec = two_frame_extended_comfort(states, prev_states, ec_gap) if ec_gap is not None else None
        kept = states if return_states else None
        return final_scores(per, ec, f.unfiltered, f.human, refs, f.names, kept, call.t0)


#: the v2 reactive scorer (it keeps no per-call state; each thread needs its own ReactiveWorld)
REACTIVE_EPDM_SCORER = ReactiveEPDMScorer()


def score_candidates_v2_reactive(
    scene: MetricScene,
    candidates,
    interval_s: float,
    lane_graph: LaneGraph,
    backend: Optional[str] = None,
    human_filter: bool = True,
    previous_states: Optional[np.ndarray] = None,
    previous_time_us: Optional[int] = None,
    world: Optional[ReactiveWorld] = None,
    return_states: bool = False,
    shortcut: bool = True,
) -> EPDMScores:
    """NAVSIM v2.2 ``pdm_score`` with ``NavsimIDMTrafficAgents`` (+ ``compute_final_scores``) of (N, T, 3)
    ego-frame candidates, each submitted alone: :meth:`ReactiveEPDMScorer.score` of
    :data:`REACTIVE_EPDM_SCORER`. Same fields and EC handling as ``score_candidates_v2``; ``lane_graph``: the
    lanes the IDM agents drive on (scenes.lane_graph); ``world``: the scene's :class:`ReactiveWorld` (built when
    None); ``shortcut``: see :class:`ReactiveEPDMScorer`."""
    return REACTIVE_EPDM_SCORER.score(
        scene,
        candidates,
        interval_s,
        context=world,
        backend=backend,
        return_states=return_states,
        lane_graph=lane_graph,
        human_filter=human_filter,
        previous_states=previous_states,
        previous_time_us=previous_time_us,
        shortcut=shortcut,
    )
