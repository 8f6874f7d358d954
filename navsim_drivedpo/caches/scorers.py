"""The cache builder's scorer: a scorer spec resolved to a scorer object, and one scene scored into a packed row.

A scorer is called as ``scorer(metric_scene, candidates (N, T, 3), interval_s)`` and has ``version`` and
``metric_set``: ours (``scoring.scorer.Scorer``), one named ``module:attribute``, or a plain function wrapped in a
:class:`FunctionScorer`. :func:`score_scene` checks the result against the metric set's formula and packs it
(``caches.packing``, docs/cache_format.md).
"""

from __future__ import annotations

import importlib
import sys
from typing import Any, Callable, Dict, Optional

import numpy as np

from ..scoring.metric_sets import SCORE_KEY
from .format import PDMS_MAX_ERROR, CacheError, PackError

#: the scorer's ``score`` must equal NC·DAC·(5EP+5TTC+2C)/12 within this (else the scene fails: the cache
#: stores sub-scores and derives PDMS, so a scorer whose score disagrees would be silently misrepresented)
SCORE_CONSISTENCY_TOL = 1e-5

#: the default scorer of the v2 metric set (NAVSIM v2.2 one-stage EPDMS, log replay), by name: worker processes
#: import it (``module:function``)
V2_SCORER = "navsim_drivedpo.scoring.v2:score_candidates_v2"


class FunctionScorer:
    """A plain score function ``fn(metric_scene, candidates (N, T, 3), interval_s) -> result`` as a scorer object
    (``version``, ``metric_set``, called as the function). Picklable when ``fn`` is importable by name."""

    def __init__(self, fn: Callable, version: Optional[str], metric_set: str):
        self.fn, self.version, self.metric_set = fn, version, metric_set

    def __call__(self, scene: Any, candidates: Any, interval_s: float) -> Any:
        return self.fn(scene, candidates, interval_s)

    def __repr__(self) -> str:
        return f"{getattr(self.fn, '__module__', '')}.{getattr(self.fn, '__name__', self.fn)}"


def _function_scorer(fn: Callable, label: str, require_version: bool) -> FunctionScorer:
    """A plain function's scorer: version and metric set from the ``SCORER_VERSION`` / ``METRIC_SET`` the function
    or else its module declares (the documented contract of ``--scorer MODULE:FUNCTION``; no metric set = v1.1)."""
    from ..scoring.metric_sets import get_metric_set

    module = sys.modules.get(getattr(fn, "__module__", "") or "")

    def declared(name: str) -> Any:
        value = getattr(fn, name, None)
        return getattr(module, name, None) if value is None else value

    version = declared("SCORER_VERSION")
    if version is None and require_version:
        raise CacheError(f"{label}: neither the function nor its module defines SCORER_VERSION; pass scorer_version=")
    metric_set = get_metric_set(declared("METRIC_SET")).name
    return FunctionScorer(fn, None if version is None else str(version), metric_set)


def resolve_scorer(spec: Any = None, require_version: bool = True, metric_set: Any = None) -> Any:
    """Turn a scorer spec into a scorer object (``scoring.scorer.Scorer``, or a :class:`FunctionScorer`): called as
    ``scorer(metric_scene, candidates (N, T, 3), interval_s)``, with ``version`` and ``metric_set``.

    spec: None (our scorer of ``metric_set``: ``scoring.pdm_scorer.PDM_SCORER`` for v1.1, ``scoring.v2.EPDM_SCORER``
    for v2, imported lazily), a scorer object, a ``"module:attribute"`` string naming a scorer object or a function,
    or a function ``fn(metric_scene, candidates, interval_s) -> result`` whose result has (N,) float arrays of the
    metric set's names (v1.1: nc, dac, ddc, ep, ttc, c; v2: nc, dac, ddc, tlc, ep, ttc, lk, hc) and optionally
    score; a function's version and metric set are its module's ``SCORER_VERSION`` / ``METRIC_SET``.
    """
    from ..scoring.metric_sets import get_metric_set
    from ..scoring.scorer import Scorer

    if spec is None:
        try:
            wanted = get_metric_set(metric_set).name
        except ValueError as e:
            raise CacheError(f"--metric-set: {e}") from None
        if wanted == "v2":
            from ..scoring.v2 import EPDM_SCORER

            return EPDM_SCORER
        from ..scoring.pdm_scorer import PDM_SCORER

        return PDM_SCORER
    label = f"score function {spec!r}"
    if isinstance(spec, str):
        mod_name, _, attr = spec.partition(":")
        if not mod_name or not attr:
            raise CacheError(f"--scorer '{spec}': expected MODULE:FUNCTION")
        try:
            spec = getattr(importlib.import_module(mod_name), attr)
        except (ImportError, AttributeError) as e:
            raise CacheError(f"--scorer '{spec}': cannot import ({e})") from None
        label = f"--scorer '{mod_name}:{attr}'"
    if isinstance(spec, (Scorer, FunctionScorer)):
        if spec.version is None and require_version:
            raise CacheError(f"{label}: the scorer has no version; pass scorer_version=")
        return spec
    if callable(spec):
        return _function_scorer(spec, label, require_version)
    raise CacheError(f"score function: expected None, 'module:function' or a callable, got {type(spec).__name__}")


def _with_optional(ms: Any, vals: Dict[str, np.ndarray], res: Any, n: int) -> Optional[np.ndarray]:
    """The set's score with its optional weighted metrics (v2's EC) where the result has them finite (NAVSIM's
    score includes EC when the scene has a previous frame): ``ms.score``; None when the result has none finite."""
    extra = {}
    for m in ms.optional:
        v = res.get(m) if isinstance(res, dict) else getattr(res, m, None)
        if v is not None:
            v = np.asarray(v, np.float64).reshape(-1)
            if v.shape == (n,) and np.any(np.isfinite(v)):
                extra[m] = np.where(np.isfinite(v), v, np.nan)
    if not extra:
        return None
    return ms.score({**vals, **extra})


def score_scene(metric: Any, poses: np.ndarray, interval_s: float, scorer: Any, metric_set: Any = None) -> bytes:
    """Score all anchors ``poses`` (N, T, 3) on one metric scene and return the packed ``3·N``-byte row.

    scorer: a scorer object (:func:`resolve_scorer`). metric_set: how to pack (``caches.packing``); None = the
    scorer's own ``metric_set``.
    Raises :class:`PackError` when the result cannot be packed or its ``score`` disagrees with the set's formula
    (v2: with or without EC, whichever the result's ``ec`` says; the row stores the one-stage sub-scores).
    """
    from .packing import packing_for

    packing = packing_for(metric_set if metric_set is not None else scorer.metric_set)
    ms = packing.metric_set
    n = int(poses.shape[0])
    res = scorer(metric, poses, interval_s)
    row = packing.pack(res, n)
    score = res["score"] if isinstance(res, dict) else getattr(res, "score", None)
    if score is not None:
        g = lambda k: np.asarray(res[k] if isinstance(res, dict) else getattr(res, k), np.float64)
        vals = {m: g(m) for m in ms.names}
        derived = ms.score(vals)
        with_optional = _with_optional(ms, vals, res, n)
        s = np.asarray(score, np.float64).reshape(-1)
        if s.shape != (n,):
            raise PackError(f"score has shape {np.shape(score)}, expected ({n},)")
        err = np.abs(s - (derived if with_optional is None else with_optional))
        if not np.all(err <= SCORE_CONSISTENCY_TOL):
            i = int(np.nanargmax(np.where(np.isfinite(err), err, np.inf)))
            label = ms.formula_label
            raise PackError(f"scorer's score {s[i]!r} at anchor {i} disagrees with {label} = {derived[i]!r}")
        q = packing.unpack(*packing.split(np.frombuffer(row, np.uint8), n))[SCORE_KEY]
        if np.max(np.abs(q - derived), initial=0.0) > PDMS_MAX_ERROR:  # cannot happen: bound is 5.5e-6
            raise PackError("EP quantisation changed the score by more than 1e-3")
    return row
