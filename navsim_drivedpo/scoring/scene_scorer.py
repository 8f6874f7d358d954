"""The scorer as a library: a scene prepared once, then any number of candidate batches (docs/scorer_api.md).

:class:`SceneScorer` holds one scene and the per-scene context of one metric set (map polygons and their
raster, reference, objects, centreline, v2's red lights and ego history, the reactive IDM world), built once;
every :meth:`SceneScorer.score` call then pays only for its candidates. :func:`score_scenes` scores one batch per
scene for many scenes in one call. NAVSIM MetricCache objects come in through
``integrations.navsim_adapter.metric_cache_to_scene`` (or ``integrations.scene_scorer_from_metric_cache``).

Thread safety: SceneScorers may be shared by threads, and their :meth:`SceneScorer.score` calls run one at a
time (one process-wide lock, :data:`SCORE_LOCK`): concurrent calls into the compiled kernels aborted the process
(SIGABRT inside a comfort kernel, about 1 run in 6 of four threads sharing one scorer), and the calls release the
GIL only in parts anyway, so threads gave little speed-up. Use processes (one SceneScorer per process and scene)
for throughput.
"""

from __future__ import annotations

import threading
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ..scenes.metric_scene import MetricScene
from ..simulation.backend import resolve_backend
from .scene_context import ScoringContext
from .scorer import Scorer, ScoreResult

#: serializes SceneScorer.score across threads (module docstring, "Thread safety")
SCORE_LOCK = threading.RLock()
#: the traffic models of the v2 scorers
TRAFFIC = ("non_reactive", "reactive")


def get_scorer(metric_set: str = "v1.1", traffic: str = "non_reactive") -> Scorer:
    """The scorer object of a metric set (``"v1.1"`` NAVSIM v1.1 PDMS, ``"v2"`` NAVSIM v2.2 EPDMS) and, for v2, of a
    traffic model (``"non_reactive"`` log replay, NAVSIM's one-stage default, or ``"reactive"`` IDM agents)."""
    from .metric_sets import get_metric_set

    name = get_metric_set(metric_set).name
    if traffic not in TRAFFIC:
        raise ValueError(f"traffic: expected one of {', '.join(TRAFFIC)}, got {traffic!r}")
    if name == "v1.1":
        if traffic != "non_reactive":
            raise ValueError("traffic 'reactive' needs metric_set 'v2' (NAVSIM v1.1 replays the log)")
        from .pdm_scorer import PDM_SCORER

        return PDM_SCORER
    if traffic == "reactive":
        from .v2.reactive import REACTIVE_EPDM_SCORER

        return REACTIVE_EPDM_SCORER
    from .v2.epdms import EPDM_SCORER

    return EPDM_SCORER


class SceneScorer:
    """One scene, prepared once for one metric set; :meth:`score` scores (N, T, 3) candidate batches.

    scene: a :class:`MetricScene` (see :meth:`from_file`, :meth:`from_json` for files and pdm-scene/1
    documents). metric_set: ``"v1.1"`` or ``"v2"``; traffic: ``"non_reactive"`` or ``"reactive"`` (v2 only; needs
    ``lane_graph``). backend: ``"numpy"`` / ``"numba"`` / None (``$DRIVEDPO_BACKEND``, else numba when installed),
    resolved once here. options: the scorer's keyword options for every call (v2: ``human_filter``,
    ``previous_states``, ``previous_time_us``; reactive: ``shortcut``). warm: build the map raster now (else on
    the first batch of >= ~100 candidates), so that no batch pays for it.
    """

    def __init__(
        self,
        scene: MetricScene,
        metric_set: str = "v1.1",
        *,
        traffic: str = "non_reactive",
        lane_graph: Any = None,
        backend: Optional[str] = None,
        warm: bool = True,
        **options: Any,
    ):
        self.scene = scene
        self.scorer = get_scorer(metric_set, traffic)
        self.backend = resolve_backend(backend)
        self.options = dict(options)
        if traffic == "reactive":
            self.options["lane_graph"] = lane_graph
        self.context = self.scorer.prepare(scene, **({"lane_graph": lane_graph} if traffic == "reactive" else {}))
        if warm:
            base = _scoring_context(self.context)
            if len(base.polygons):
                base.map_raster(self.backend)

    # --------------------------------------------------------------------------------------------- sources
    @classmethod
    def from_file(cls, path: str, metric_set: str = "v1.1", **kwargs: Any) -> "SceneScorer":
        """From a scene file: our ``*.scene.npz`` or a pdm-scene/1 ``.json`` (its lane graph, when it has one, is
        used for ``traffic="reactive"``)."""
        from ..scenes.scene_json import load_metric_scene, load_scene_json_with_lane_graph

        if str(path).endswith(".json"):
            scene, graph = load_scene_json_with_lane_graph(path)
            if kwargs.get("traffic") == "reactive" and kwargs.get("lane_graph") is None:
                kwargs["lane_graph"] = graph
            return cls(scene, metric_set, **kwargs)
        if kwargs.get("traffic") == "reactive" and kwargs.get("lane_graph") is None:
            from ..scenes.io import load_scene

            rec = load_scene(path, with_sensors=False)
            kwargs["lane_graph"] = rec.lane_graph
            return cls(rec.metric, metric_set, **kwargs)
        return cls(load_metric_scene(path), metric_set, **kwargs)

    @classmethod
    def from_json(cls, document: Dict[str, Any], metric_set: str = "v1.1", **kwargs: Any) -> "SceneScorer":
        """From a parsed pdm-scene/1 document (``json.load`` of a scene JSON); its lane graph serves
        ``traffic="reactive"``."""
        from ..scenes.lane_graph import lane_graph_from_json_dict
        from ..scenes.scene_json import scene_from_json_dict

        if kwargs.get("traffic") == "reactive" and kwargs.get("lane_graph") is None:
            kwargs["lane_graph"] = lane_graph_from_json_dict(document)
        return cls(scene_from_json_dict(document), metric_set, **kwargs)

    # ------------------------------------------------------------------------------------------- identity
    @property
    def metric_set(self) -> str:
        return self.scorer.metric_set

    @property
    def version(self) -> str:
        return self.scorer.version

    @property
    def token(self) -> str:
        return self.scene.token

    def __repr__(self) -> str:
        return f"SceneScorer({self.token!r}, metric_set={self.metric_set!r}, backend={self.backend!r})"

    # ---------------------------------------------------------------------------------------------- scoring
    def score(
        self, candidates: Any, interval_s: float = 0.1, return_states: bool = False, **options: Any
    ) -> ScoreResult:
        """Score (N, T, 3) ego-frame candidates (x [m], y [m], heading [rad] of the rear axle; pose k at
        (k + 1) x ``interval_s`` s, T x interval_s <= 5 s: any sampling NAVSIM accepts, e.g. 40 x 0.1 s or
        8 x 0.5 s). Returns the scorer's result: (N,) float64 arrays of the metric set (``nc``, ``dac``, ``ep``,
        ...; v1.1 ``PDMScores``, v2 ``EPDMScores``) and ``score`` (PDMS / EPDMS). ``options`` override the ones
        given at construction for this call."""
        opts = {**self.options, **options}
        with SCORE_LOCK:
            return self.scorer.score(
                self.scene,
                candidates,
                interval_s,
                context=self.context,
                backend=self.backend,
                return_states=return_states,
                **opts,
            )

    def rewards(self, candidates: Any, interval_s: float = 0.1, **options: Any) -> np.ndarray:
        """(N,) float64 scores (PDMS or EPDMS) of the candidates: :meth:`score`'s ``score``."""
        return self.score(candidates, interval_s, **options).score


def _scoring_context(context: Any) -> ScoringContext:
    """The map-and-reference context inside a scorer's per-scene context (v1.1: itself; v2: ``V2Context.ctx``;
    reactive: ``ReactiveWorld.base``)."""
    from .v2.epdms import V2Context
    from .v2.reactive import ReactiveWorld

    if isinstance(context, V2Context):
        return context.ctx
    if isinstance(context, ReactiveWorld):
        return context.base
    return context


def score_scenes(
    scorers: Sequence[SceneScorer], candidates: Sequence[Any], interval_s: float = 0.1, **options: Any
) -> List[ScoreResult]:
    """One batch per scene: ``candidates[i]`` (N_i, T, 3) scored on ``scorers[i]``; the results in order. The
    batches may differ in N (a policy's samples per scene)."""
    if len(scorers) != len(candidates):
        raise ValueError(f"candidates: {len(candidates)} batches for {len(scorers)} scenes")
    return [s.score(c, interval_s, **options) for s, c in zip(scorers, candidates)]
