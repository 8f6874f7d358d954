"""NAVSIM v2.2's two-stage (pseudo-simulation, navhard) aggregation over per-token score tables.

Plain functions reproducing ``planning/script/run_pdm_score.py`` (v2.2) after all tokens are scored
(docs/pdms_v2_reactive.md §4): ``create_scene_aggregators`` (``SceneAggregator.aggregate_scores``: two-frame
extended comfort per (now, previous) pair of both stages, Gaussian pseudo-closed-loop weights of the second
stage), ``compute_final_scores`` (EPDMS with EC, no NaN allowed), ``calculate_individual_mapping_scores``
(stage-one, stage-two and combined means) and the CSV table with ``*_stage_one`` / ``*_stage_two`` columns and
the three summary rows.

Score table (one row per token, NAVSIM's column names): ``token``, ``valid``, ``frame_type`` ("original" /
"synthetic"), ``start_time`` [s], ``endpoint_x`` / ``endpoint_y`` (the submitted trajectory's last pose,
global), ``start_point_x`` / ``start_point_y`` (the frame's ego rear axle), ``ego_simulated_states`` ((41, 11)
arrays), the eight ``PDMResults`` metric columns, ``multiplicative_metrics_prod``, ``weighted_metrics`` and
``weighted_metrics_array`` ((5,) arrays in WeightedMetricIndex order EP, TTC, LK, HC, EC).
Mapping: ``{(now_token, previous_token): [(stage_two_now, stage_two_previous), ...]}`` (NAVSIM's
``reactive_all_mapping``).
"""

from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import numpy as np
import pandas as pd

from ..scoring.metric_sets import SCORE_COLUMN
from ..scoring.metric_sets import V2 as _V2
from ..scoring.v2.comfort_v2 import two_frame_extended_comfort

Mapping = Dict[Tuple[str, str], List[Tuple[str, str]]]
SIGMA_SQUARED = 0.1
#: the two-frame extended comfort column (NAVSIM v2)
EC_COLUMN = _V2.optional["ec"]
#: the eight PDMResults metric columns of NAVSIM v2 (scoring/metric_sets.py, the one home of the names)
METRIC_COLUMNS = tuple(_V2.navsim_names[m] for m in _V2.results_order)
#: NAVSIM's per-token aggregation columns of a score row (the score here comes from the metric columns and EC)
AGGREGATE_COLUMNS = ("weighted_metrics", "weighted_metrics_array", "multiplicative_metrics_prod")
SUMMARY_TOKENS = ("extended_pdm_score_stage_one", "extended_pdm_score_stage_two", "extended_pdm_score_combined")


def pseudo_closed_loop_weights(
    endpoint_xy: Sequence[float], start_points_xy: np.ndarray, sigma_squared: float = SIGMA_SQUARED
) -> np.ndarray:
    """``SceneAggregator.calculate_pseudo_closed_loop_weights``: exp(-d^2 / (2 sigma^2)) of the squared distance
    from the first-stage endpoint to each second-stage start point, normalised; uniform when the sum is ~0
    (``np.isclose``) or NaN."""
    pts = np.asarray(start_points_xy, dtype=np.float64).reshape(-1, 2)
    x1, y1 = float(endpoint_xy[0]), float(endpoint_xy[1])
    d2 = (x1 - pts[:, 0]) ** 2 + (y1 - pts[:, 1]) ** 2
    w = np.exp(-d2 / (2 * sigma_squared))
    total = w.sum()
    if np.isclose(total, 0.0) or np.isnan(total):
        return np.full(len(pts), 1.0 / len(pts))
    return w / total


def two_frame_comfort(now_row: pd.Series, prev_row: pd.Series, interval_s: float = 0.1) -> float:
    """``SceneAggregator._compute_two_frame_comfort`` of two score-table rows (0 < gap < 0.55 s)."""
    gap = float(now_row["start_time"]) - float(prev_row["start_time"])
    if not 0 < gap < 0.55:
        raise ValueError(f"Invalid interval {gap}")
    k = round(gap / interval_s)
    cur = np.asarray(now_row["ego_simulated_states"], dtype=np.float64)[None]
    prev = np.asarray(prev_row["ego_simulated_states"], dtype=np.float64)
    return float(two_frame_extended_comfort(cur, prev, k)[0])


def aggregate_pair(df: pd.DataFrame, now: str, prev: str, second_stage: List[Tuple[str, str]]) -> pd.DataFrame:
    """``SceneAggregator.aggregate_scores()`` (both stages) on a token-indexed table: rows token,
    two_frame_extended_comfort, weight."""
    ec = two_frame_comfort(df.loc[now], df.loc[prev])
    updates = [{"token": now, EC_COLUMN: ec, "weight": 1.0}, {"token": prev, EC_COLUMN: ec, "weight": 1.0}]
    weight_map: Dict[str, float] = {}
    for first, col in ((now, 0), (prev, 1)):
        toks = [pair[col] for pair in second_stage]
        rows = df.loc[toks]
        w = pseudo_closed_loop_weights(
            (df.loc[first, "endpoint_x"], df.loc[first, "endpoint_y"]),
            np.stack([rows["start_point_x"].to_numpy(float), rows["start_point_y"].to_numpy(float)], axis=1),
        )
        weight_map.update(dict(zip(toks, w)))  # later duplicates win, as NAVSIM's dict(zip(...))
    for a, b in second_stage:
        ec2 = two_frame_comfort(df.loc[a], df.loc[b])
        updates.append({"token": a, EC_COLUMN: ec2, "weight": weight_map[a]})
        updates.append({"token": b, EC_COLUMN: ec2, "weight": weight_map[b]})
    return pd.DataFrame(updates)


def create_scene_aggregators(mappings: Mapping, score_df: pd.DataFrame) -> pd.DataFrame:
    """``run_pdm_score.create_scene_aggregators``: EC and weight of every mapped token (NaN elsewhere); the
    simulated states column is dropped. A token updated by two pairs makes NAVSIM's ``DataFrame.update``
    fail (duplicate labels); this raises ValueError in that case."""
    df = score_df.copy()
    df[EC_COLUMN] = np.nan
    df["weight"] = np.nan
    df = df.set_index("token")
    parts = [aggregate_pair(df, now, prev, list(second)) for (now, prev), second in mappings.items()]
    upd = pd.concat(parts, ignore_index=True)
    if upd["token"].duplicated().any():
        raise ValueError(f"tokens in more than one pair: {sorted(set(upd['token'][upd['token'].duplicated()]))}")
    upd = upd.set_index("token")
    for col in (EC_COLUMN, "weight"):
        vals = upd[col].reindex(df.index)
        keep = vals.notna()
        df.loc[keep, col] = vals[keep]
    df = df.reset_index()
    return df.drop(columns=["ego_simulated_states"])


def compute_final_scores(df: pd.DataFrame) -> pd.DataFrame:
    """``run_pdm_score.compute_final_scores`` (two stages): every token's EPDMS with its EC (the metric set's score,
    ``V2.score``, on the metric columns and EC; NAVSIM's arithmetic), no NaN EC allowed; NAVSIM's aggregation
    columns (:data:`AGGREGATE_COLUMNS`) dropped."""
    out = df.reset_index(drop=True).copy()
    if out[EC_COLUMN].isna().any():
        raise ValueError(f"Found NaN in '{EC_COLUMN}'. Please check aggregator completeness.")
    cols = _V2.field_of_column
    out[SCORE_COLUMN] = _V2.score({m: out[c].to_numpy(np.float64) for c, m in cols.items() if m != SCORE_COLUMN})
    return out.drop(columns=list(AGGREGATE_COLUMNS))


def _weighted_average(df: pd.DataFrame, cols: List[str]) -> pd.Series:
    if df.empty:
        return pd.Series([np.nan] * len(cols), index=cols)
    w = df["weight"].to_numpy(np.float64)
    total = w.sum()
    if total == 0:
        return pd.Series([np.nan] * len(cols), index=cols)
    return pd.Series((df[cols].to_numpy(np.float64) * w[:, None]).sum(axis=0) / total, index=cols)


def calculate_individual_mapping_scores(df: pd.DataFrame, mappings: Mapping) -> Tuple[pd.Series, ...]:
    """``run_pdm_score.calculate_individual_mapping_scores``: (combined, stage one, stage two) means over the
    score columns of ``df`` (every column but token / weight). Per pair (now, previous): stage-one = the
    frame's row, stage-two = the weighted mean of its second-stage frames; combined = the mean over the pair of
    stage-one x stage-two; all three averaged over pairs (NaN-skipping)."""
    cols = [c for c in df.columns if c not in {"weight", "token"}]
    groups, s1, s2 = [], [], []
    for (orig, prev), pairs in mappings.items():
        firsts = [p[0] for p in pairs if len(p) > 0]
        seconds = [p[1] for p in pairs if len(p) > 1]
        a1 = _weighted_average(df[df["token"] == orig], cols)
        a2 = _weighted_average(df[df["token"].isin(firsts)], cols)
        b1 = _weighted_average(df[df["token"] == prev], cols)
        b2 = _weighted_average(df[df["token"].isin(seconds)], cols)
        s1 += [a1, b1]
        s2 += [a2, b2]
        groups.append((a1 * a2 + b1 * b2) / 2)
    return pd.DataFrame(groups).mean(), pd.DataFrame(s1).mean(), pd.DataFrame(s2).mean()


def score_columns(df: pd.DataFrame) -> List[str]:
    """``main``'s score columns: PDMResults names (the eight metrics after compute_final_scores), EC, score."""
    names = set(METRIC_COLUMNS) | set(AGGREGATE_COLUMNS)
    return [
        c
        for c in df.columns
        if (any(n in c for n in names | {"pdm_score"}) or c in (EC_COLUMN, "score")) and c != "pdm_score"
    ]


def two_stage_table(score_df: pd.DataFrame, mappings: Mapping) -> pd.DataFrame:
    """The two-stage CSV table of ``run_pdm_score.main``: per token ``token, valid, <col>_stage_one ...,
    <col>_stage_two ..., score`` and the rows extended_pdm_score_stage_one / _stage_two / _combined."""
    return stage_table(compute_final_scores(create_scene_aggregators(mappings, score_df)), mappings)


def stage_table(df: pd.DataFrame, mappings: Mapping, valid: bool = True) -> pd.DataFrame:
    """``run_pdm_score.main`` after the final scores: the per-token stage columns and the three summary rows
    (their ``valid`` = ``valid``, NAVSIM's ``pseudo_closed_loop_valid``) of a table with ``frame_type``,
    ``weight``, the metric columns, EC and ``score``."""
    cols = score_columns(df)
    combined, st1, st2 = calculate_individual_mapping_scores(df[cols + ["token", "weight"]], mappings)
    original = df["frame_type"].astype(str).str.lower().str.endswith("original")
    synthetic = df["frame_type"].astype(str).str.lower().str.endswith("synthetic")
    for c in cols:
        df.loc[original, f"{c}_stage_one"] = df.loc[original, c]
        df.loc[synthetic, f"{c}_stage_two"] = df.loc[synthetic, c]
    df = df.drop(columns=cols)
    df["score"] = df["score_stage_one"].combine_first(df["score_stage_two"])
    df = df.drop(columns=["score_stage_one", "score_stage_two"])
    c1 = [f"{c}_stage_one" for c in cols if c != "score"]
    c2 = [f"{c}_stage_two" for c in cols if c != "score"]
    df = df[["token", "valid"] + c1 + c2 + ["score"]]
    rows = []
    for token, parts in zip(SUMMARY_TOKENS, ((st1, "one"), (st2, "two"), (None, None))):
        r = pd.Series(index=df.columns, dtype=object)
        r["token"] = token
        r["valid"] = valid
        if token == "extended_pdm_score_combined":
            r["score"] = combined["score"]
            for src, suffix in ((st1, "one"), (st2, "two")):
                for c in src.index:
                    if c not in ("token", "valid", "score"):
                        r[f"{c}_stage_{suffix}"] = src[c]
        else:
            src, suffix = parts
            r["score"] = src.get("score", np.nan)
            for c in src.index:
                if c not in ("token", "valid", "score"):
                    r[f"{c}_stage_{suffix}"] = src[c]
        rows.append(r)
    return pd.concat([df, pd.DataFrame(rows)], ignore_index=True)
