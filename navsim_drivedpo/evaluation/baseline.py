"""PDM-Closed as a privileged reference (``drivedpo baseline pdm-closed``): its own plan scored on a scene folder."""

from __future__ import annotations

import os
from typing import Dict, List, Sequence, Tuple

from ..scoring.metric_sets import SCORE_COLUMN, V1_1

#: the metrics averaged by :func:`mean_scores`: v1.1's metrics and its score (scoring.metric_sets)
MEAN_KEYS: Tuple[str, ...] = V1_1.names + (SCORE_COLUMN,)


def pdm_closed_scores(scenes_dir: str, split: str = "test", progress: bool = False):
    """(tokens, PDMScores list) of PDM-Closed's own 40-pose plan (0.1 s) scored with ``score_candidates``.

    ``split`` picks the sub-folder of ``scenes_dir`` when there is one (a suite); otherwise ``scenes_dir`` is used.
    """
    from ..agent.pdm_closed_agent import INTERVAL_S, PDMClosedAgent
    from ..scenes.io import list_scene_files, load_scene
    from ..scoring import score_candidates

    root = os.path.join(scenes_dir, split) if split and os.path.isdir(os.path.join(scenes_dir, split)) else scenes_dir
    files = list_scene_files(root)
    if not files:
        raise ValueError(f"--scenes: no *.scene.npz files under {root}")
    agent = PDMClosedAgent()
    tokens: List[str] = []
    results = []
    for i, f in enumerate(files):
        scene = load_scene(f, with_sensors=False).metric
        res = score_candidates(scene, agent.plan_poses(scene)[None], INTERVAL_S)
        tokens.append(scene.token)
        results.append(res)
        if progress:
            print(f"  {i + 1}/{len(files)} {scene.token} PDMS {float(res.score[0]):.4f}", flush=True)
    return tokens, results


def mean_scores(results: Sequence, keys: Sequence[str] = MEAN_KEYS) -> Dict[str, float]:
    """Mean of the first candidate's ``keys`` over one-candidate PDMScores."""
    return {k: sum(float(getattr(r, k)[0]) for r in results) / len(results) for k in keys}
