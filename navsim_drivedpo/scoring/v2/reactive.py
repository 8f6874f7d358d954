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
from typing import Dict, List, Optional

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
from ..pdm_scorer import validate_candidates
from ..scene_context import ScoringContext
from .comfort_v2 import two_frame_extended_comfort
from .epdms import (
    FILTERED,
    apply_human_filter,
    human_filter_applies,
    final_scores,
    previous_frame,
    MAX_CHUNK,
    PER_PROPOSAL,
    EPDMScores,
    V2Context,
    ego_box_at_start,
    history_states,
    multiplier_product,
    normalise_progress_v2,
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
    ego-frame candidates, each submitted alone. Same fields and EC handling as ``score_candidates_v2``;
    ``lane_graph``: the lanes the IDM agents drive on (scenes.lane_graph). ``reference``: (N,) arrays (the
    reference is scored once per candidate, in that candidate's IDM world). ``shortcut``: candidates whose
    ego never comes near an IDM agent's corridor nor takes an agent beyond the radius share the ego-free IDM
    world (``ReactiveWorld.shared_mask``) and are scored together in it; False simulates every candidate."""
    arr = validate_candidates(candidates, interval_s)
    backend = resolve_backend(backend)
    t0 = time.perf_counter()
    w = world if world is not None else ReactiveWorld(scene, lane_graph)
    base = w.base
    rear, start_us = scene.ego.rear_axle, int(scene.ego.time_us)
    v2 = scene.v2
    prev_states, ec_gap = previous_frame(scene, previous_states, previous_time_us)

    poses = candidates_to_global_states(arr, float(interval_s), rear, start_us, backend)
    states = simulate(poses, base.start_state, backend)
    ref_poses = base.reference_poses[None]
    N = len(arr)
    per: Dict[str, np.ndarray] = {k: np.zeros(N) for k in PER_PROPOSAL + ("ep",)}
    refs: Dict[str, np.ndarray] = {k: np.zeros(N) for k in PER_PROPOSAL}

    def _store(rows: np.ndarray, m: Dict[str, np.ndarray]) -> None:  # m: reference first, then ``rows``
        mult = multiplier_product(m)
        ep = normalise_progress_v2(m["progress_raw"][1:], mult[1:], float(m["progress_raw"][0]), float(mult[0]))
        for k in PER_PROPOSAL:
            per[k][rows] = m[k][1:]
            refs[k][rows] = m[k][0]
        per["ep"][rows] = ep

    shared = w.shared_mask(states) if shortcut and N else np.zeros(N, dtype=bool)
    rows = np.flatnonzero(shared)
    if len(rows):  # one world for all of them: scored together, the reference once
        ctx, _ = w.ego_free()
        for lo in range(0, len(rows), MAX_CHUNK):
            part = rows[lo : lo + MAX_CHUNK]
            _store(part, proposal_metrics_v2(ctx, np.concatenate([ref_poses, poses[part]]), backend))
    for i in np.flatnonzero(~shared):
        m = proposal_metrics_v2(w.context_for(states[i]), np.concatenate([ref_poses, poses[i : i + 1]]), backend)
        _store(np.array([i]), m)
    m = per
    unfiltered = {k: m[k].copy() for k in FILTERED}
    human: Dict[str, float] = {}
    filtered: List[str] = []
    if human_filter_applies(scene, human_filter):
        hposes = candidates_to_global_states(v2.human_trajectory[None], 0.5, rear, start_us, backend)
        hstates = simulate(hposes, base.start_state, backend)
        hm = proposal_metrics_v2(w.context_for(hstates[0]), hposes, backend, with_history=False)
        human, filtered = apply_human_filter(m, hm)
    ec = two_frame_extended_comfort(states, prev_states, ec_gap) if ec_gap is not None else None
    return final_scores(m, ec, unfiltered, human, refs, filtered, states if return_states else None, t0)
