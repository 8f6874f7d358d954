"""The two-stage aggregation (evaluation/two_stage.py) on a second NAVSIM v2.2 fixture: seeded random per-frame
rows (metrics from their value sets, smooth simulated state series, times 0.5 s apart; 4 original pairs x 3
second-stage pairs) run through NAVSIM's own ``create_scene_aggregators``, ``compute_final_scores`` and
``calculate_individual_mapping_scores`` (dev/navsim_parity/v2/make_two_stage_fixture.py): EC of every pair
equal, weights, final scores and the combined / stage-one / stage-two summaries within 1e-12."""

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
)

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2", "two_stage.npz")


def _inputs():
    fx = np.load(FIX)
    tokens = [str(t) for t in fx["tokens"]]
    mappings = {
        (str(n), str(p)): [(str(a), str(b)) for a, b in zip(sn, sp)]
        for n, p, sn, sp in zip(fx["mapping_now"], fx["mapping_prev"], fx["second_now"], fx["second_prev"])
    }
    originals = {t for pair in mappings for t in pair}
    rows = []
    for i, t in enumerate(tokens):
        m = dict(zip(METRIC_COLUMNS, map(float, fx["metrics"][i])))
        mult = m["no_at_fault_collisions"] * m["drivable_area_compliance"]
        mult = mult * m["traffic_light_compliance"] * m["driving_direction_compliance"]
        rows.append(
            {
                "token": t,
                "valid": True,
                "frame_type": "original" if t in originals else "synthetic",
                "start_time": int(fx["time_us"][i]) * 1e-6,
                "endpoint_x": float(fx["endpoint"][i, 0]),
                "endpoint_y": float(fx["endpoint"][i, 1]),
                "start_point_x": float(fx["start_point"][i, 0]),
                "start_point_y": float(fx["start_point"][i, 1]),
                "ego_simulated_states": fx["states"][i],
                **m,
                "multiplicative_metrics_prod": mult,
                "weighted_metrics": np.array(
                    [
                        m["ego_progress"],
                        m["time_to_collision_within_bound"],
                        m["lane_keeping"],
                        m["history_comfort"],
                        0.0,
                    ]
                ),
                "weighted_metrics_array": np.array([5.0, 5.0, 2.0, 2.0, 2.0]),
            }
        )
    return fx, tokens, pd.DataFrame(rows), mappings


def test_aggregation_equals_navsim_on_random_rows():
    fx, tokens, df, mappings = _inputs()
    out = compute_final_scores(create_scene_aggregators(mappings, df)).set_index("token").loc[tokens]
    ec = out["two_frame_extended_comfort"].to_numpy()
    assert np.array_equal(ec, fx["ec"]) and 0 < ec.sum() < len(ec)  # both EC outcomes occur
    np.testing.assert_allclose(out["weight"].to_numpy(), fx["weight"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["score"].to_numpy(), fx["score"], rtol=0, atol=1e-12)
    cols = [str(c) for c in fx["summary_columns"]]
    table = out.reset_index()[cols + ["token", "weight"]]
    combined, st1, st2 = calculate_individual_mapping_scores(table, mappings)
    for got, key in ((combined, "combined"), (st1, "stage_one"), (st2, "stage_two")):
        np.testing.assert_allclose(got[cols].to_numpy(float), fx[key], rtol=0, atol=1e-12, err_msg=key)


def test_weights_uniform_when_far_and_bad_gap_refused():
    w = pseudo_closed_loop_weights([0.0, 0.0], np.array([[1e3, 0.0], [0.0, 2e3], [5e3, 5e3]]))
    assert np.array_equal(w, np.full(3, 1.0 / 3.0))
    _, _, df, mappings = _inputs()
    (now, prev) = next(iter(mappings))
    df.loc[df["token"] == prev, "start_time"] = float(df.loc[df["token"] == now, "start_time"].iloc[0]) - 0.6
    with pytest.raises(ValueError, match="Invalid interval"):
        create_scene_aggregators({(now, prev): mappings[(now, prev)]}, df)
