"""NAVSIM v2.2 extended PDM score (EPDMS): docs/pdms_v2.md."""

from .epdms import EPDMScores, V2Context, score_candidates_v2

__all__ = ["EPDMScores", "V2Context", "score_candidates_v2"]
