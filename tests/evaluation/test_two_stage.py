"""Two-stage aggregation (evaluation/two_stage.py) against NAVSIM v2.2's own ``run_pdm_score`` functions.

Fixture tests/fixtures/navsim_v2_reactive/two_stage.npz: a hand-made score table (3 original pairs with 2, 3
and 2 second-stage pairs; one group far from its endpoints, so uniform weights) run through NAVSIM's
``create_scene_aggregators``, ``compute_final_scores`` and ``calculate_individual_mapping_scores``
(dev/navsim_parity/v2_reactive/make_two_stage_fixture.py).
"""

import os

import numpy as np
import pandas as pd
import pytest

from navsim_drivedpo.evaluation.two_stage import (
    METRIC_COLUMNS,
    calculate_individual_mapping_scores,
    compute_final_scores,
    create_scene_aggregators,
    pseudo_closed_loop_weights,
    score_columns,
    two_stage_table,
)

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2_reactive", "two_stage.npz")


def _inputs():
    z = np.load(FIX)
    recs = []
    for i, tok in enumerate(z["tokens"]):
        m = z["metrics"][i]
        rec = {"token": str(tok), "valid": True, "frame_type": str(z["frame_type"][i])}
        rec["start_time"] = float(z["start_time"][i])
        rec.update({k: float(v) for k, v in zip(METRIC_COLUMNS, m)})
        rec["multiplicative_metrics_prod"] = float(m[0] * m[1] * m[2] * m[3])
        rec["weighted_metrics"] = np.array([m[4], m[5], m[6], m[7], 0.0])
        rec["weighted_metrics_array"] = np.array([5.0, 5.0, 2.0, 2.0, 2.0])
        rec["pdm_score"] = 0.0
        rec["endpoint_x"], rec["endpoint_y"] = z["end"][i]
        rec["start_point_x"], rec["start_point_y"] = z["start"][i]
        rec["ego_simulated_states"] = z["states"][i]
        recs.append(rec)
    mappings = {}
    for now, prev, pairs in zip(z["map_now"], z["map_prev"], z["map_pairs"]):
        mappings[(str(now), str(prev))] = [tuple(p.split(",")) for p in str(pairs).split(";")]
    return z, pd.DataFrame(recs), mappings


def test_against_navsim_functions():
    z, df, mappings = _inputs()
    agg = create_scene_aggregators(mappings, df)
    final = compute_final_scores(agg).set_index("token")
    tokens = [str(t) for t in z["tokens"]]
    np.testing.assert_array_equal(final.loc[tokens, "two_frame_extended_comfort"].to_numpy(float), z["ec"])
    np.testing.assert_allclose(final.loc[tokens, "weight"].to_numpy(float), z["weight"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(final.loc[tokens, "score"].to_numpy(float), z["score"], rtol=0, atol=1e-15)
    assert set(z["ec"]) == {0.0, 1.0}  # both EC outcomes occur
    final = final.reset_index()
    cols = score_columns(final)
    assert cols == [str(c) for c in z["score_cols"]]
    comb, s1, s2 = calculate_individual_mapping_scores(final[cols + ["token", "weight"]], mappings)
    for got, want in ((comb, z["combined"]), (s1, z["stage_one"]), (s2, z["stage_two"])):
        np.testing.assert_allclose(got[cols].to_numpy(float), want, rtol=0, atol=1e-14)


def test_table_rows():
    z, df, mappings = _inputs()
    t = two_stage_table(df, mappings).set_index("token")
    cols = [str(c) for c in z["score_cols"]]
    i = cols.index("score")
    assert t.loc["extended_pdm_score_combined", "score"] == pytest.approx(z["combined"][i], abs=1e-14)
    assert t.loc["extended_pdm_score_stage_one", "score"] == pytest.approx(z["stage_one"][i], abs=1e-14)
    assert t.loc["extended_pdm_score_stage_two", "score"] == pytest.approx(z["stage_two"][i], abs=1e-14)
    j = cols.index("ego_progress")
    assert t.loc["extended_pdm_score_combined", "ego_progress_stage_two"] == pytest.approx(z["stage_two"][j], abs=1e-14)
    # per-token rows: original frames fill *_stage_one, synthetic ones *_stage_two
    assert np.isnan(float(t.loc["orig_0_now", "ego_progress_stage_two"]))
    assert np.isnan(float(t.loc["syn_0_0_now", "ego_progress_stage_one"]))


def test_weights_and_errors():
    w = pseudo_closed_loop_weights((0.0, 0.0), np.array([[0.0, 0.1], [0.3, 0.0]]))
    e = np.exp(-np.array([0.01, 0.09]) / 0.2)
    np.testing.assert_allclose(w, e / e.sum(), rtol=0, atol=1e-16)
    np.testing.assert_array_equal(
        pseudo_closed_loop_weights((0.0, 0.0), np.array([[900.0, 0], [0, 900.0]])), [0.5, 0.5]
    )
    z, df, mappings = _inputs()
    agg = create_scene_aggregators(mappings, df)
    agg.loc[0, "two_frame_extended_comfort"] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        compute_final_scores(agg)
    (now, prev), pairs = next(iter(mappings.items()))
    with pytest.raises(ValueError, match="more than one pair"):  # NAVSIM's DataFrame.update fails here
        create_scene_aggregators({**mappings, (now, prev): pairs + pairs[:1]}, df)
