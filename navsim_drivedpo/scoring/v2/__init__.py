"""NAVSIM v2.2 extended PDM score (EPDMS): docs/pdms_v2.md."""

from .epdms import EPDM_SCORER, EPDMScorer, EPDMScores, V2Context, score_candidates_v2
from .version import METRIC_SET, SCORER_VERSION

__all__ = [
    "EPDM_SCORER",
    "EPDMScorer",
    "EPDMScores",
    "V2Context",
    "score_candidates_v2",
    "SCORER_VERSION",
    "METRIC_SET",
]
