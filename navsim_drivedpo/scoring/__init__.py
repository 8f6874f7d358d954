"""Self-contained PDM score of NAVSIM v1.1 (no nuPlan / NAVSIM import), vectorized over candidates."""

from ..common.lazy import lazy_exports
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the same names, for type checkers and the layer test
    from .pdm_scorer import PDM_SCORER, PDMScorer, PDMScores, score_candidates
    from .scene_context import ScoringContext
    from .scene_scorer import SceneScorer, get_scorer, score_scenes
    from .scorer import Scorer, ScoreResult

#: public name -> module that defines it, imported on first access (:func:`__getattr__`)
_LAZY = {
    "PDMScores": ".pdm_scorer",
    "PDMScorer": ".pdm_scorer",
    "PDM_SCORER": ".pdm_scorer",
    "score_candidates": ".pdm_scorer",
    "ScoringContext": ".scene_context",
    "SceneScorer": ".scene_scorer",
    "get_scorer": ".scene_scorer",
    "score_scenes": ".scene_scorer",
    "Scorer": ".scorer",
    "ScoreResult": ".scorer",
}

SCORER_VERSION = "drivedpo-pdms-1.1.1"  # bump when any scored number can change (1.1.1: the ahead-angle edge, TTC)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())  # PEP 562 (common/lazy.py)
