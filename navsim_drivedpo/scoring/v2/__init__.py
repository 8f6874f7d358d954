"""NAVSIM v2.2 extended PDM score (EPDMS): docs/pdms_v2.md."""

from .epdms import EPDMScores, V2Context, score_candidates_v2

__all__ = ["EPDMScores", "V2Context", "score_candidates_v2", "SCORER_VERSION", "METRIC_SET"]

#: recorded in the header of every v2 cache this scorer builds; bump when any scored number can change
SCORER_VERSION = "drivedpo-epdms-2.2.0"
#: the metric set ``score_candidates_v2`` produces (``scoring.metric_sets``): what a cache of it stores
METRIC_SET = "v2"
