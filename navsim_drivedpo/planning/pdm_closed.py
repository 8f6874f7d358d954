"""PDM-Closed, the reference planner of NAVSIM v1.1's metric caching, on our own scorer (no NAVSIM import).

What NAVSIM's ``MetricCacheProcessor`` runs, step by step (docs/pdm_closed.md):

1. Paths: the centreline (``scene.centerline``; see ``centerline`` below) and its ±1 m lateral offsets.
2. Proposals: every path x every IDM policy (speed-limit fractions 0.2 .. 1.0 of the lane speed limit;
   our maps carry no speed limits, so of the 15 m/s fallback), 15 proposals, unrolled 40 steps at 0.1 s.
   Each step: the leading obstacle in the path's corridor (re-searched every 2nd step, held in between,
   zero at step 1), one IDM Euler step, the pose at the new progress on the path.
3. The planner's observation (``forecast.build_observation``): constant-velocity forecast of the current
   detections plus the red route lane connectors as static obstacles.
4. Simulation (LQR + kinematic bicycle) and scoring of the 15 proposals together by our PDM scorer
   (``score_proposals``) against that observation; EP normalised over the 15 proposals.
5. The best proposal (first maximum) is unrolled further to 50 steps: 51 states (0 .. 5 s) of
   (x, y, heading), velocity / acceleration / steering 0, exactly what NAVSIM caches as ``trajectory``.

NAVSIM v1.1's PDM-Closed does **not** apply the PDM emergency brake (the class exists but is not called);
``PDMClosedConfig(emergency_brake=True)`` enables our re-implementation of it (``emergency_brake.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np
import shapely

from ..common.vehicle import HALF_LENGTH, PACIFICA_WIDTH
from ..scenes.metric_scene import MetricScene
from ..scoring.pdm_scorer import PROGRESS_THRESHOLD, aggregate, score_proposals
from ..scoring.scene_context import ScoringContext
from .forecast import PlannerObservation, _ring, build_observation, ego_box, scoring_objects
from .idm import IDM_PROGRESS, IDM_VELOCITY, LEAD_LENGTH_REAR, LEAD_PROGRESS, LEAD_VELOCITY, IDMPolicies
from .paths import PlannerPath, wrap_angle

NUM_REFERENCE_STATES = 51


@dataclass(frozen=True)
class PDMClosedConfig:
    """NAVSIM v1.1 metric-caching configuration of PDM-Closed."""

    trajectory_poses: int = 50
    proposal_poses: int = 40
    interval_s: float = 0.1
    speed_limit_fractions: Sequence[float] = (0.2, 0.4, 0.6, 0.8, 1.0)
    fallback_target_velocity: float = 15.0
    min_gap: float = 1.0
    headway_time: float = 1.5
    accel_max: float = 1.5
    decel_max: float = 3.0
    lateral_offsets: Optional[Sequence[float]] = (-1.0, 1.0)
    map_radius: float = 100.0
    leading_agent_update_rate: int = 2
    observation_sample_res: int = 2
    emergency_brake: bool = False  # NAVSIM v1.1 metric caching: off


@dataclass
class PDMClosedResult:
    """Planner output and internals. trajectory (51, 8) global; proposals (P, 51, 3) unrolled poses
    (only ``best`` is filled beyond step 40); scores (P,); metrics: per-proposal arrays."""

    trajectory: np.ndarray
    best: int
    scores: np.ndarray
    proposals: np.ndarray
    metrics: Dict[str, np.ndarray]
    target_velocities: np.ndarray
    braked: bool = False


class _Unroller:
    """Proposal state arrays and their step functions (one instance per planning call)."""

    def __init__(
        self,
        paths: List[PlannerPath],
        policies: IDMPolicies,
        targets: np.ndarray,
        obs: PlannerObservation,
        cfg: PDMClosedConfig,
        ego_xy: np.ndarray,
        ego_speed: float,
    ):
        self.paths, self.policies, self.targets, self.obs, self.cfg = paths, policies, targets, obs, cfg
        K = len(policies)
        self.lateral = np.repeat(np.arange(len(paths)), K)
        self.longitudinal = np.tile(np.arange(K), len(paths))
        P, T = len(self.lateral), cfg.trajectory_poses + 1
        self.se2 = np.zeros((P, T, 3))
        self.idm = np.zeros((P, T, 2))
        self.lead = np.zeros((P, T, 3))
        self._corridor: Dict[int, object] = {}
        self._max_target = float(np.max(targets))
        self.ego_point = shapely.Point(*ego_xy)
        self.ego_speed = float(ego_speed)

    def batches(self) -> Dict[int, np.ndarray]:
        return {lat: np.flatnonzero(self.lateral == lat) for lat in range(len(self.paths))}

    def initialize(self, batch: np.ndarray) -> None:
        path = self.paths[self.lateral[batch[0]]]
        progress = float(path.project(self.ego_point))
        self.idm[batch, 0, IDM_PROGRESS] = progress
        self.idm[batch, 0, IDM_VELOCITY] = self.ego_speed
        self.se2[batch, 0] = path.interpolate([progress])[0]

    def corridor(self, proposal: int):
        lat = int(self.lateral[proposal])
        if lat not in self._corridor:
            start = self.idm[proposal, 0, IDM_PROGRESS]
            end = start + abs(self._max_target) * self.cfg.trajectory_poses * self.cfg.interval_s
            line = self.paths[lat].substring(start, end)
            self._corridor[lat] = shapely.buffer(line, PACIFICA_WIDTH / 2, cap_style="square")
        return self._corridor[lat]

    def update_leading(self, batch: np.ndarray, t: int) -> None:
        if t % self.cfg.leading_agent_update_rate != 0:
            self.lead[batch, t] = self.lead[batch, t - 1]
            return
        obs = self.obs
        s = obs.sample_index(t)
        path = self.paths[self.lateral[batch[0]]]
        hits = obs.trees[s].query(self.corridor(batch[0]), predicate="intersects")
        hits = [int(g) for g in hits if not obs.collided[g]]
        progress = {g: float(path.project(shapely.Point(*obs.centroids[s][g]))) for g in hits}
        buf = np.zeros(3)  # shared across the batch, as NAVSIM's generator (fields persist between proposals)
        for p in batch:
            ego_prog = self.idm[p, t - 1, IDM_PROGRESS]
            ahead = [g for g, pr in progress.items() if pr > ego_prog]
            if ahead:
                pose = self.se2[p, t - 1]
                ego_poly = _ring(ego_box(pose))
                dists = shapely.distance(ego_poly, obs.polygons[s][ahead])
                k = int(np.argmin(dists))
                g = ahead[k]
                buf[LEAD_PROGRESS] = ego_prog + dists[k]
                if not obs.is_red[g]:
                    buf[LEAD_VELOCITY] = self._lead_velocity(pose[2], g)
            else:
                buf[LEAD_PROGRESS] = self.paths[self.lateral[p]].length
                buf[LEAD_LENGTH_REAR] = HALF_LENGTH  # vehicle length / 2
            self.lead[p, t] = buf

    def _lead_velocity(self, ego_heading: float, g: int) -> float:
        """Speed of an agent projected on the ego heading (0 for static objects)."""
        if self.obs.types[g] not in ("VEHICLE", "PEDESTRIAN", "BICYCLE"):
            return 0.0
        rel = wrap_angle(self.obs.heading[g] - ego_heading)
        return float(np.cos(rel) * self.obs.speed[g])

    def step(self, batch: np.ndarray, t: int) -> None:
        self.update_leading(batch, t)
        self.idm[batch, t] = self.policies.propagate(
            self.idm[batch, t - 1], self.lead[batch, t], self.longitudinal[batch], self.targets, self.cfg.interval_s
        )
        path = self.paths[self.lateral[batch[0]]]
        self.se2[batch, t] = path.interpolate(self.idm[batch, t, IDM_PROGRESS])


def planner_paths(centerline: np.ndarray, lateral_offsets: Optional[Sequence[float]]) -> List[PlannerPath]:
    """Centreline first, then one parallel path per lateral offset."""
    base = PlannerPath(centerline[:, :3])
    return [base] + [base.offset(float(off)) for off in (lateral_offsets or ())]


def planner_context(
    scene: MetricScene, obs: PlannerObservation, ctx: Optional[ScoringContext] = None
) -> ScoringContext:
    """The scorer context of the scene with the planner's forecast observation instead of the ground truth."""
    ctx = ctx if ctx is not None else ScoringContext.build(scene)
    return dataclasses.replace(ctx, objects=scoring_objects(obs), raster=ctx.raster)


def score_batch(ctx: ScoringContext, poses: np.ndarray) -> Dict[str, np.ndarray]:
    """Simulate and score proposals (P, 41, 3) together; EP normalised over the batch (PDMScorer)."""
    m = score_proposals(ctx, poses)
    mult = m.nc * m.dac
    adj = m.progress_raw * mult
    mx = np.max(adj)
    if mx > PROGRESS_THRESHOLD:
        ep = adj / mx
    else:
        ep = np.ones(len(adj))
        ep[mult == 0.0] = 0.0
    score = aggregate(m.nc, m.dac, ep, m.ttc, m.c, m.ddc)
    return {
        "nc": m.nc,
        "dac": m.dac,
        "ddc": m.ddc,
        "ep": ep,
        "ttc": m.ttc,
        "c": m.c,
        "progress_raw": m.progress_raw,
        "score": score,
    }


def run_pdm_closed(
    scene: MetricScene,
    config: Optional[PDMClosedConfig] = None,
    current_mask: Optional[np.ndarray] = None,
    speed_limit_mps: Optional[float] = None,
    context: Optional[ScoringContext] = None,
) -> PDMClosedResult:
    """PDM-Closed on a MetricScene with all internals (see ``plan_pdm_closed``)."""
    cfg = config or PDMClosedConfig()
    if cfg.trajectory_poses < cfg.proposal_poses:
        raise ValueError("PDMClosedConfig: trajectory_poses must be >= proposal_poses")
    base_ctx = context if context is not None else ScoringContext.build(scene)
    start = base_ctx.start_state  # footprint rear axle, float32-valued velocity / acceleration
    paths = planner_paths(np.asarray(scene.centerline, np.float64), cfg.lateral_offsets)
    policies = IDMPolicies(
        np.asarray(cfg.speed_limit_fractions, np.float64),
        cfg.fallback_target_velocity,
        cfg.min_gap,
        cfg.headway_time,
        cfg.accel_max,
        cfg.decel_max,
    )
    targets = policies.target_velocities(speed_limit_mps)
    obs = build_observation(
        scene,
        start[:3],
        scene.route_lane_ids,
        current_mask,
        cfg.map_radius,
        cfg.trajectory_poses + 1,
        cfg.observation_sample_res,
        cfg.interval_s,
    )
    un = _Unroller(paths, policies, targets, obs, cfg, start[:2], start[3])
    for batch in un.batches().values():
        un.initialize(batch)
        for t in range(1, cfg.proposal_poses + 1):
            un.step(batch, t)
    ctx = planner_context(scene, obs, base_ctx)
    metrics = score_batch(ctx, un.se2[:, : cfg.proposal_poses + 1])
    best = int(np.argmax(metrics["score"]))
    one = np.array([best])
    for t in range(cfg.proposal_poses + 1, cfg.trajectory_poses + 1):
        un.step(one, t)
    traj = np.zeros((cfg.trajectory_poses + 1, 8))
    traj[:, :3] = un.se2[best]
    braked = False
    if cfg.emergency_brake:
        from .emergency_brake import brake_if_emergency

        brake = brake_if_emergency(scene, ctx, un.se2[best, : cfg.proposal_poses + 1], cfg)
        if brake is not None:
            traj, braked = brake, True
    return PDMClosedResult(traj, best, metrics["score"], un.se2.copy(), metrics, targets, braked)


def plan_pdm_closed(
    scene: MetricScene,
    config: Optional[PDMClosedConfig] = None,
    current_mask: Optional[np.ndarray] = None,
    speed_limit_mps: Optional[float] = None,
) -> np.ndarray:
    """PDM-Closed's 5 s plan: (51, 8) global states at 10 Hz from ``scene.ego.time_us``, columns
    (x, y, heading, vx, vy, ax, ay, steering); as NAVSIM caches it, only the poses are non-zero.

    current_mask: (O,) tracks of the current frame (default: those present at step 0; a track seen in one
    2 Hz frame only is present at every step of the 10 Hz observation, so pass the mask when known).
    speed_limit_mps: the starting lane's speed limit (None: the 15 m/s fallback, our maps have none).
    """
    return run_pdm_closed(scene, config, current_mask, speed_limit_mps).trajectory


def with_pdm_closed_reference(
    metric_scene: MetricScene, current_mask: Optional[np.ndarray] = None, speed_limit_mps: Optional[float] = None
) -> MetricScene:
    """A copy of the scene whose reference is PDM-Closed's plan (``reference_origin = "pdm_closed"``)."""
    ref = plan_pdm_closed(metric_scene, current_mask=current_mask, speed_limit_mps=speed_limit_mps)
    return dataclasses.replace(metric_scene, reference=ref, reference_origin="pdm_closed")


def to_ego_frame(trajectory: np.ndarray, rear_axle: np.ndarray, num_poses: int = 40) -> np.ndarray:
    """Global (R, >=3) states (index 0 = t 0) -> (num_poses, 3) ego-frame poses at t = 0.1 .. num_poses * 0.1 s."""
    x0, y0, h0 = (float(v) for v in rear_axle[:3])
    p = np.asarray(trajectory, np.float64)[1 : num_poses + 1, :3]
    dx, dy = p[:, 0] - x0, p[:, 1] - y0
    c, s = np.cos(h0), np.sin(h0)
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(p[:, 2] - h0)], axis=1)
