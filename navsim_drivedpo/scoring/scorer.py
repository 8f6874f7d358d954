"""One scorer interface: the :class:`Scorer` protocol and the orchestration every chunked scorer shares.

A scorer scores (N, T, 3) ego-frame candidates (x [m], y [m], heading [rad] of the rear axle; first pose at
``interval_s`` seconds) of one scene, each as NAVSIM scores a trajectory submitted alone, and returns a
:class:`ScoreResult` with (N,) float64 arrays of its metric set's names (``scoring.metric_sets``) plus
``score``. Implementations: :class:`.pdm_scorer.PDMScorer` (NAVSIM v1.1 PDMS), :class:`.v2.epdms.EPDMScorer`
(NAVSIM v2.2 EPDMS, log replay) and :class:`.v2.reactive.ReactiveEPDMScorer` (v2.2, reactive IDM traffic).

:meth:`ChunkedScorer.score` is the one orchestration: validate the candidates, resolve the backend, build (or
reuse) the per-scene context, score the reference, score the candidates in chunks of ``max_chunk``,
normalise EP against the reference, apply the set's filter (v2: the human-agent filter), build the result.
Subclasses fill in the per-set steps (:meth:`prepare`, :meth:`reference`, :meth:`chunk`, :meth:`ep`,
:meth:`filter`, :meth:`result`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Protocol, Tuple, runtime_checkable

import numpy as np

from ..simulation.backend import resolve_backend

#: candidates per chunk: bounds the per-call memory (~100 MB of temporaries per 8192 candidates)
MAX_CHUNK = 8192


@runtime_checkable
class ScoreResult(Protocol):
    """What every scorer returns: per-candidate (N,) float64 arrays named after the metric set's metrics
    (``nc``, ``dac``, ``ep``, ...), ``score`` (the set's aggregate), ``progress_raw`` [m], ``reference`` (the
    reference proposal's metrics), ``states`` ((N, 41, 11) simulated states when asked for, else None) and
    ``seconds`` (wall time of the call)."""

    score: np.ndarray
    progress_raw: np.ndarray
    reference: Dict[str, Any]
    states: Optional[np.ndarray]
    seconds: float

    def as_dict(self) -> Dict[str, np.ndarray]: ...


@runtime_checkable
class Scorer(Protocol):
    """A scorer of one metric set. ``metric_set``: ``"v1.1"`` or ``"v2"`` (``scoring.metric_sets``);
    ``version``: the scorer version recorded in the caches it builds (bumped when any scored number can
    change). ``prepare(scene)`` builds the per-scene context once; ``score(scene, candidates, interval_s,
    context=..., backend=..., return_states=..., **options)`` scores a batch (the context is built when not
    given); calling the scorer is ``score``."""

    metric_set: str
    version: str

    def prepare(self, scene: Any, **options: Any) -> Any: ...

    def score(
        self,
        scene: Any,
        candidates: Any,
        interval_s: float,
        *,
        context: Any = None,
        backend: Optional[str] = None,
        return_states: bool = False,
        **options: Any,
    ) -> ScoreResult: ...

    def __call__(self, scene: Any, candidates: Any, interval_s: float, **kwargs: Any) -> ScoreResult: ...


def validate_candidates(candidates: Any, interval_s: Any) -> np.ndarray:
    """(N, T, 3) float64 copy of ``candidates`` after the input checks (one-line ValueError naming the field
    and the reason): numeric, shape (N >= 1, T >= 1, 3), finite, positive ``interval_s``, T x interval_s <= 5 s."""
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


class StageTimer:
    """CPU seconds per stage into a dict (``stage_times`` of the v1.1 scorer); a no-op without one."""

    def __init__(self, times: Optional[Dict[str, float]]):
        self.times = times
        self.t = time.process_time() if times is not None else 0.0

    def __call__(self, stage: str) -> None:
        if self.times is not None:
            now = time.process_time()
            self.times[stage] = self.times.get(stage, 0.0) + now - self.t
            self.t = now

    def restart(self) -> None:
        """Start the next stage's clock now (time spent since the last stage is not counted)."""
        if self.times is not None:
            self.t = time.process_time()


@dataclass
class Call:
    """One scoring call's inputs after validation: the scene, the (N, T, 3) float64 candidates, the sampling
    interval [s], the resolved backend, whether states are kept, the scorer-specific options, a stage timer
    and per-call scratch data of the scorer (``data``)."""

    scene: Any
    candidates: np.ndarray
    interval_s: float
    backend: str
    return_states: bool
    options: Dict[str, Any]
    tick: StageTimer
    t0: float
    data: Dict[str, Any] = field(default_factory=dict)


@dataclass
class Filtered:
    """What a metric set's filter did: the metrics before it, the filter's own figures (v2: the human
    trajectory's metrics) and the names of the metrics it reset."""

    unfiltered: Dict[str, np.ndarray] = field(default_factory=dict)
    human: Dict[str, float] = field(default_factory=dict)
    names: List[str] = field(default_factory=list)


class ChunkedScorer:
    """The shared orchestration of :meth:`score`; subclasses set ``metric_set``, ``version``,
    ``per_proposal`` (the per-proposal metric names their :meth:`chunk` returns, concatenated over chunks) and
    implement the per-set steps. Instances hold no per-call state: one scorer object may be used from several
    threads at once as long as each thread scores with its own context (contexts fill per-scene caches on first
    use, see ``ScoringContext``)."""

    metric_set: str = ""
    version: str = ""
    per_proposal: Tuple[str, ...] = ()
    max_chunk: int = MAX_CHUNK

    def __repr__(self) -> str:
        return f"{type(self).__name__}(metric_set={self.metric_set!r}, version={self.version!r})"

    def __call__(self, scene: Any, candidates: Any, interval_s: float, **kwargs: Any) -> ScoreResult:
        return self.score(scene, candidates, interval_s, **kwargs)

    # ------------------------------------------------------------------------------------------ the steps
    def prepare(self, scene: Any, **options: Any) -> Any:
        """The per-scene context (everything that depends on the scene only), built once per scene."""
        raise NotImplementedError

    def begin(self, call: Call, ctx: Any) -> None:
        """Per-call preparation once the context is known (default: nothing)."""

    def reference(self, call: Call, ctx: Any) -> Dict[str, np.ndarray]:
        """The reference proposal's per-proposal metrics, arrays of shape (1,)."""
        raise NotImplementedError

    def chunk(self, call: Call, ctx: Any, candidates: np.ndarray) -> Dict[str, np.ndarray]:
        """Per-proposal metrics of a chunk of candidates (``per_proposal`` names, plus ``states`` when
        ``call.return_states``)."""
        raise NotImplementedError

    def ep(self, call: Call, m: Dict[str, np.ndarray], ref: Dict[str, np.ndarray]) -> np.ndarray:
        """EP of every candidate in its two-proposal batch with the reference."""
        raise NotImplementedError

    def filter(self, call: Call, ctx: Any, m: Dict[str, np.ndarray]) -> Filtered:
        """The metric set's filter, in place on ``m`` (default: none)."""
        return Filtered()

    def result(
        self, call: Call, m: Dict[str, np.ndarray], ref: Dict[str, np.ndarray], filtered: Filtered
    ) -> ScoreResult:
        raise NotImplementedError

    # ------------------------------------------------------------------------------------ the orchestration
    def score(
        self,
        scene: Any,
        candidates: Any,
        interval_s: float,
        *,
        context: Any = None,
        backend: Optional[str] = None,
        return_states: bool = False,
        **options: Any,
    ) -> ScoreResult:
        """Score (N, T, 3) candidates of ``scene`` (``context``: the scene's :meth:`prepare`, built when None;
        ``backend``: "numpy" / "numba" / None for the default, the same results either way)."""
        tick = StageTimer(options.get("stage_times"))
        arr = validate_candidates(candidates, interval_s)
        call = Call(scene, arr, float(interval_s), resolve_backend(backend), bool(return_states), options, tick, 0.0)
        self.check_options(call)
        call.t0 = time.perf_counter()
        ctx = context if context is not None else self.prepare(scene, **self.prepare_options(options))
        self.begin(call, ctx)
        ref = self.reference(call, ctx)
        parts = [self.chunk(call, ctx, arr[lo : lo + self.max_chunk]) for lo in range(0, len(arr), self.max_chunk)]
        m = {k: np.concatenate([p[k] for p in parts]) for k in self.per_proposal}
        if return_states:
            m["states"] = np.concatenate([p["states"] for p in parts])
        for k in parts[0]:
            if k not in m and k != "states":  # per-chunk extras (v2: EC), concatenated as well
                m[k] = np.concatenate([p[k] for p in parts])
        m["ep"] = self.ep(call, m, ref)
        return self.result(call, m, ref, self.filter(call, ctx, m))

    def check_options(self, call: Call) -> None:
        """Reject options this scorer does not know (one-line ValueError)."""
        unknown = sorted(set(call.options) - set(self.options))
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown option(s) {', '.join(unknown)}")

    #: the keyword options :meth:`score` accepts beyond the common ones
    options: Tuple[str, ...] = ()

    def prepare_options(self, options: Dict[str, Any]) -> Dict[str, Any]:
        """The options :meth:`prepare` needs when :meth:`score` builds the context itself (default: none)."""
        return {}
