"""NAVSIM v2.2 two-stage aggregation (scoring/v2/two_stage.py) against NAVSIM's own ``create_scene_aggregators``,
``compute_final_scores`` and ``calculate_individual_mapping_scores`` (fixture from
tools/navsim_parity/v2/make_two_stage_fixture.py): EC of every pair equal, weights, final scores and the
combined / stage-one / stage-two summaries within 1e-12."""

import os

import numpy as np
import pytest

from navsim_drivedpo.scoring.v2.two_stage import METRICS, FrameScore, aggregate_two_stage, pseudo_closed_loop_weights

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2", "two_stage.npz")


def _inputs():
    fx = np.load(FIX)
    tokens = [str(t) for t in fx["tokens"]]
    frames = {
        t: FrameScore(
            dict(zip(METRICS, map(float, fx["metrics"][i]))),
            fx["states"][i],
            int(fx["time_us"][i]),
            fx["endpoint"][i],
            fx["start_point"][i],
        )
        for i, t in enumerate(tokens)
    }
    mappings = {
        (str(n), str(p)): [(str(a), str(b)) for a, b in zip(sn, sp)]
        for n, p, sn, sp in zip(fx["mapping_now"], fx["mapping_prev"], fx["second_now"], fx["second_prev"])
    }
    return fx, tokens, frames, mappings


def test_two_stage_aggregation_matches_navsim():
    fx, tokens, frames, mappings = _inputs()
    res = aggregate_two_stage(frames, mappings)
    ec = np.array([res.ec[t] for t in tokens])
    assert np.array_equal(ec, fx["ec"]) and 0 < ec.sum() < len(ec)
    np.testing.assert_allclose([res.weight[t] for t in tokens], fx["weight"], rtol=0, atol=1e-12)
    np.testing.assert_allclose([res.score[t] for t in tokens], fx["score"], rtol=0, atol=1e-12)
    names = list(METRICS) + ["ec", "score"]
    for key in ("combined", "stage_one", "stage_two"):
        got = np.array([getattr(res, key)[n] for n in names])
        np.testing.assert_allclose(got, fx[key], rtol=0, atol=1e-12, err_msg=key)


def test_weights_uniform_when_far_and_reject_bad_gap():
    w = pseudo_closed_loop_weights([0.0, 0.0], [[1e3, 0.0], [0.0, 2e3], [5e3, 5e3]])
    assert np.array_equal(w, np.full(3, 1.0 / 3.0))
    _, tokens, frames, mappings = _inputs()
    (now, prev) = next(iter(mappings))
    frames[prev].start_time_us = frames[now].start_time_us - 600000
    with pytest.raises(ValueError, match="frame gap"):
        aggregate_two_stage(frames, {(now, prev): mappings[(now, prev)]})
