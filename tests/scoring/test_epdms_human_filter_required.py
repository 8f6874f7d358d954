"""NAVSIM v2.2 runs the human-agent filter on every ORIGINAL frame and fails without its human trajectory
(``transform_trajectory(metric_cache.human_trajectory, ...)``); both of our v2 scorers refuse the same way, naming
the field, and score synthetic frames and ``human_filter=False`` without it (scoring/v2/epdms.human_filter_applies)."""

import dataclasses
import json
import os

import numpy as np
import pytest

from navsim_drivedpo.scenes.lane_graph import lane_graph_from_json_dict
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2
from navsim_drivedpo.scoring.v2.epdms import human_filter_applies
from navsim_drivedpo.scoring.v2.reactive import score_candidates_v2_reactive

SCENE = os.path.join(
    os.path.dirname(__file__), "..", "fixtures", "navsim_v2_reactive", "scenes", "straight_3lane_lead.json"
)
CAND = np.stack([np.arange(1, 9) * 4.0, np.zeros(8), np.zeros(8)], 1)[None]


@pytest.fixture(scope="module")
def scene():
    with open(SCENE) as fh:
        graph = lane_graph_from_json_dict(json.load(fh))
    return load_scene_json(SCENE), graph


def test_original_frame_without_human_is_refused(scene):
    m, graph = scene
    assert human_filter_applies(m)
    no_human = dataclasses.replace(m, v2=dataclasses.replace(m.v2, human_trajectory=None))
    with pytest.raises(ValueError, match=r"navsim_v2.human_trajectory.*original frame"):
        score_candidates_v2(no_human, CAND, 0.5)
    with pytest.raises(ValueError, match=r"navsim_v2.human_trajectory"):
        score_candidates_v2_reactive(no_human, CAND, 0.5, graph)
    off = score_candidates_v2(no_human, CAND, 0.5, human_filter=False)
    assert off.score[0] == score_candidates_v2(m, CAND, 0.5, human_filter=False).score[0]


def test_synthetic_and_blockless_frames_need_no_human(scene):
    m, _ = scene
    syn = dataclasses.replace(m, v2=dataclasses.replace(m.v2, human_trajectory=None, synthetic=True))
    assert not human_filter_applies(syn)
    assert np.isfinite(score_candidates_v2(syn, CAND, 0.5).score[0])
    assert not human_filter_applies(dataclasses.replace(m, v2=None))
