"""Two-stage (navhard, pseudo-simulation) evaluation of an agent: NAVSIM v2.2 ``run_pdm_score.py`` on scene files.

What NAVSIM's script does, and what this module does the same way (docs/pdms_v2_reactive.md §4, docs/evaluation.md):

1. every frame of the mapping (:mod:`.two_stage_mapping`; stage one: the original frames now / previous, stage two:
   the synthetic frames) is handed to the agent (``AgentInput``, as in the one-stage evaluation) and its trajectory
   is scored ALONE with EPDMS (v2.2 semantics), with the REACTIVE IDM traffic by default (NAVSIM's
   ``cfg.traffic_agents_policy.reactive`` for both stages; the scorer object ``scoring.v2.reactive.
   REACTIVE_EPDM_SCORER``, which needs the scene's lane graph) or the log replay (``traffic="non_reactive"``:
   ``scoring.v2.EPDM_SCORER``), or any v2 scorer object given as ``scorer``;
   the human-agent filter on original frames only;
2. per frame the row NAVSIM builds: the PDMResults columns, ``frame_type``, ``start_time`` [s]
   (``metric_cache.timepoint.time_s``), the trajectory's last pose in global coordinates (``endpoint_x/y``,
   nuPlan ``relative_to_absolute_poses`` from ``metric_cache.ego_state.rear_axle``), the frame's rear axle
   (``start_point_x/y``), the (41, 11) simulated states;
3. :func:`~.two_stage.create_scene_aggregators` (two-frame EC of every (now, previous) pair of both stages,
   Gaussian weights of the second stage), :func:`~.two_stage.compute_final_scores`, and the CSV of
   :func:`~.two_stage.stage_table`: per token ``<metric>_stage_one`` / ``<metric>_stage_two`` and ``score``,
   then ``extended_pdm_score_stage_one``, ``_stage_two`` and ``_combined`` (the headline number).

Where NAVSIM differs (said here so that nobody has to find out): a token whose agent or scoring fails gives a row
with ``valid=False`` and NaN metrics in both; NAVSIM's aggregation then raises, its ``except`` branch sets every
weight to 1 and the script dies on the missing ``score`` column. Here the run finishes: ``valid`` of the three
summary rows is False (NAVSIM's ``pseudo_closed_loop_valid``), every weight is 1, each token's ``score`` is its
one-stage EPDMS without EC, and ``summary.txt`` / ``failures.json`` say which tokens failed and why. Tokens of
the scene directory outside the mapping are not scored (NAVSIM scores them and then fails on their NaN EC).
Mapping tokens without a scene file are an error before anything runs.
"""

from __future__ import annotations

import time
import traceback
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import pandas as pd

from ..scoring.metric_sets import V2 as _V2
from .common import resolve_scorer, traffic_of
from .evaluate import SHORT_NAMES_V2, Failure, _agent_name, call_agent, trajectory_array, write_run_files
from .two_stage import (
    EC_COLUMN,
    METRIC_COLUMNS,
    SUMMARY_TOKENS,
    compute_final_scores,
    create_scene_aggregators,
    stage_table,
)
from .two_stage_mapping import Mapping, resolve_frames, stage_of_tokens

__all__ = [
    "TRAFFIC_POLICIES",
    "two_stage_scorer",
    "frame_row",
    "score_frames",
    "aggregate",
    "evaluate_two_stage",
    "format_two_stage_summary",
]

#: NAVSIM v2.2 traffic-agent policies (``traffic_agents_policy.reactive`` = navsim_IDM_traffic_agents,
#: ``.non_reactive`` = log_replay_traffic_agents); run_pdm_score.py uses the reactive one for both stages
TRAFFIC_POLICIES = ("reactive", "non_reactive")
#: PDMResults metric name -> EPDMScores field (the one home of the names is scoring/metric_sets.py)
_FIELD_OF = {_V2.navsim_names[m]: m for m in _V2.results_order}
#: the weighted metrics in WeightedMetricIndex order (EP, TTC, LK, HC, then EC) and their weights
_WEIGHTED = _V2.weighted
WEIGHTS = np.array([_V2.weights[m] for m in _WEIGHTED] + list(_V2.optional_weights.values()), dtype=np.float64)
ONE_STAGE_SCORE = "epdms_one_stage"  # our extra column: the frame's EPDMS before the two-frame EC


def _frame_type(metric: Any) -> str:
    v2 = getattr(metric, "v2", None)
    return "synthetic" if (v2 is not None and v2.synthetic) else "original"


def two_stage_scorer(scorer: Any = None, traffic: Optional[str] = None) -> Tuple[Any, str]:
    """(scorer object, traffic) of a two-stage run: ``scorer`` (a v2 ``scoring.scorer.Scorer``; its traffic is
    :func:`~.common.traffic_of`) or, when None, the v2 scorer of ``traffic`` (default ``"reactive"``, NAVSIM's). A
    ``traffic`` that contradicts the scorer's, or a scorer of another metric set, is a ValueError."""
    if traffic is not None and traffic not in TRAFFIC_POLICIES:
        raise ValueError(f"traffic: expected one of {TRAFFIC_POLICIES}, got {traffic!r}")
    if scorer is None:
        traffic = traffic or "reactive"
        return resolve_scorer(None, "v2", traffic), traffic
    scorer = resolve_scorer(scorer, "v2")
    own = traffic_of(scorer)
    if traffic is not None and traffic != own:
        raise ValueError(f"traffic: {traffic!r}, but the scorer {scorer!r} drives {own} traffic")
    return scorer, own


def frame_row(
    metric: Any,
    trajectory: Any,
    traffic: Optional[str] = None,
    lane_graph: Any = None,
    backend: Optional[str] = None,
    scorer: Any = None,
) -> Dict[str, Any]:
    """NAVSIM ``run_pdm_score``'s score row of one frame (module docstring, step 2) for the agent's ``trajectory``
    on the metric scene ``metric``, scored with ``scorer`` (a v2 scorer object; None: the one of ``traffic``,
    default reactive: :func:`two_stage_scorer`); ``lane_graph`` (scenes.lane_graph.LaneGraph) is required for
    reactive traffic."""
    from ..simulation.trajectory_interpolation import ego_start_pose, relative_to_absolute

    scorer, traffic = two_stage_scorer(scorer, traffic)
    poses, dt = trajectory_array(trajectory)
    options: Dict[str, Any] = {}
    if traffic == "reactive":
        if lane_graph is None:
            raise ValueError(
                "field 'lane_graph': missing; the reactive IDM traffic drives on the scene's lanes "
                "(write scenes with a lane graph, or use --traffic non_reactive)"
            )
        options["lane_graph"] = lane_graph
    s = scorer.score(metric, poses[None], dt, backend=backend, return_states=True, **options)
    origin = ego_start_pose(np.asarray(metric.ego.rear_axle, dtype=np.float64))
    end = relative_to_absolute(poses[None, -1:], origin)[0, 0]
    row: Dict[str, Any] = {
        "valid": True,
        "log_name": str(metric.log_name),
        "frame_type": _frame_type(metric),
        "start_time": int(metric.ego.time_us) * 1e-6,
        "endpoint_x": float(end[0]),
        "endpoint_y": float(end[1]),
        "start_point_x": float(origin[0]),
        "start_point_y": float(origin[1]),
        "ego_simulated_states": np.asarray(s.states[0], dtype=np.float64),
    }
    for col, key in _FIELD_OF.items():
        row[col] = float(getattr(s, key)[0])
    row["multiplicative_metrics_prod"] = float(np.prod([getattr(s, m)[0] for m in _V2.multipliers]))
    row["weighted_metrics"] = np.array([float(getattr(s, m)[0]) for m in _WEIGHTED] + [0.0] * len(_V2.optional))
    row["weighted_metrics_array"] = WEIGHTS.copy()
    row[ONE_STAGE_SCORE] = float(s.score[0])
    return row


def _failed_row(frame_type: str) -> Dict[str, Any]:
    row: Dict[str, Any] = {"valid": False, "frame_type": frame_type}
    row.update({c: float("nan") for c in METRIC_COLUMNS})
    row[ONE_STAGE_SCORE] = float("nan")
    return row


def score_frames(
    agent: Any,
    load: Callable[[str], Any],
    mapping: Mapping,
    traffic: Optional[str] = None,
    progress: bool = False,
    backend: Optional[str] = None,
    scorer: Any = None,
) -> Tuple[pd.DataFrame, List[Failure]]:
    """Score rows of every token of ``mapping`` (stage one first, then stage two, each in mapping order) and the
    failures. ``load(token)`` returns the token's :class:`~navsim_drivedpo.scenes.io.SceneRecord`; any exception
    (loading, agent, scoring, a frame whose scene type contradicts its stage) gives a failed row, as NAVSIM.
    ``scorer`` / ``traffic``: :func:`two_stage_scorer`."""
    scorer, traffic = two_stage_scorer(scorer, traffic)
    stage = stage_of_tokens(mapping)
    order = [t for t, s in stage.items() if s == "original"] + [t for t, s in stage.items() if s == "synthetic"]
    rows: List[Dict[str, Any]] = []
    failures: List[Failure] = []
    it: Any = order
    if progress:
        from tqdm import tqdm

        it = tqdm(order, desc=f"two-stage {_agent_name(agent)}", unit="frame")
    for token in it:
        try:
            record = load(token)
            metric = record.metric
            if _frame_type(metric) != stage[token]:
                place = "stage-one" if stage[token] == "original" else "stage-two"
                raise ValueError(
                    f"field 'navsim_v2.scene_type': the mapping makes it a {place} ({stage[token]}) frame, "
                    f"the scene file says {_frame_type(metric)}"
                )
            graph = getattr(record, "lane_graph", None)
            row = frame_row(metric, call_agent(agent, record), traffic, graph, backend, scorer)
            row["family"] = metric.family or ""
        except Exception as exc:  # NAVSIM: any exception -> valid=False, the run goes on
            failures.append(Failure(token, "", f"{type(exc).__name__}: {exc}", traceback.format_exc()))
            row = _failed_row(stage[token])
            row["family"] = ""
        row["token"] = token
        rows.append(row)
    return pd.DataFrame(rows), failures


def aggregate(score_df: pd.DataFrame, mapping: Mapping) -> Tuple[pd.DataFrame, bool, Optional[str]]:
    """(two-stage CSV table, pseudo_closed_loop_valid, why not) of the score rows: NAVSIM's aggregation, or the
    documented fall-back (module docstring) when it raises."""
    df = score_df.drop(columns=["log_name", "family"], errors="ignore")
    try:
        final = compute_final_scores(create_scene_aggregators(mapping, df.drop(columns=[ONE_STAGE_SCORE])))
        return stage_table(final, mapping, valid=True), True, None
    except Exception as exc:
        reason = f"{type(exc).__name__}: {exc}"
    fb = df.drop(columns=["ego_simulated_states", "weighted_metrics", "weighted_metrics_array"], errors="ignore")
    fb = fb.drop(columns=["multiplicative_metrics_prod"], errors="ignore").rename(columns={ONE_STAGE_SCORE: "score"})
    fb[EC_COLUMN] = np.nan
    fb["weight"] = 1.0
    return stage_table(fb, mapping, valid=False), False, reason


def evaluate_two_stage(
    agent: Any,
    scenes: str,
    mapping_path: str,
    out_dir: str,
    split: Optional[str] = None,
    traffic: Optional[str] = None,
    *,
    initialize: bool = True,
    progress: bool = False,
    verbose: bool = True,
    backend: Optional[str] = None,
    scorer: Any = None,
) -> pd.DataFrame:
    """Two-stage EPDMS of ``agent`` on the scene directory ``scenes`` with the mapping file ``mapping_path``
    (NAVSIM's split YAML or JSON, :func:`~.two_stage_mapping.read_mapping`). ``split``: keep the mapping's pairs
    whose now or previous frame is in that split of the manifest (NAVSIM: in the scene filter); stage-two frames
    are looked up in the whole directory. Writes ``out_dir/pdm_scores.csv`` (NAVSIM's two-stage columns +
    ``family``), ``failures.json`` and ``summary.txt`` atomically. Returns the table; ``df.attrs``: failures,
    csv_path, agent, seconds, pseudo_closed_loop_valid, fallback_reason, traffic, metric_set ("v2"),
    scorer_version. ``scorer``: a v2 scorer object, or None for the one of ``traffic`` (default ``"reactive"``,
    NAVSIM's; :func:`two_stage_scorer`)."""
    from ..scenes.io import load_scene

    if traffic is not None and traffic not in TRAFFIC_POLICIES:
        raise ValueError(f"--traffic: expected one of {', '.join(TRAFFIC_POLICIES)}, got {traffic!r}")
    scorer, traffic = two_stage_scorer(scorer, traffic)
    mapping, stage, index = resolve_frames(scenes, mapping_path, split)

    def load(token: str) -> Any:
        return load_scene(index[token].path)

    t0 = time.perf_counter()
    if initialize:
        agent.initialize()
    rows, failures = score_frames(agent, load, mapping, traffic, progress=progress, backend=backend, scorer=scorer)
    for f in failures:
        f.file = f.file or index[f.token].path
    table, valid, reason = aggregate(rows, mapping)
    family = dict(zip(rows["token"], rows["family"]))
    table["family"] = [family.get(t, "") for t in table["token"]]
    seconds = time.perf_counter() - t0
    n1 = sum(1 for s in stage.values() if s == "original")
    title = (
        f"{_agent_name(agent)}: two-stage EPDMS, {len(mapping)} pairs, {n1} stage-one + {len(stage) - n1} stage-two "
        f"frames, {traffic} traffic" + (f" (split {split})" if split else "")
    )
    if getattr(mapping, "left_out", None):  # never silent: the pairs the split left out are named in the summary
        from .two_stage_mapping import describe_left_out

        title += "\nleft out: " + describe_left_out(mapping.left_out, mapping_path, split)
    text = format_two_stage_summary(table, failures, valid, reason, title)
    write_run_files(out_dir, table, failures, text, agent, seconds, verbose=verbose)
    table.attrs.update(pseudo_closed_loop_valid=valid, fallback_reason=reason, traffic=traffic)
    table.attrs.update(metric_set=scorer.metric_set, scorer_version=scorer.version)
    return table


#: the summary's columns: NAVSIM v2's metric columns (METRIC_COLUMNS) and EC, with the one-stage table's short names
_SHORT = {c: SHORT_NAMES_V2[c] for c in METRIC_COLUMNS + (EC_COLUMN,)}


def format_two_stage_summary(
    table: pd.DataFrame, failures: Sequence[Failure], valid: bool, reason: Optional[str], title: str = ""
) -> str:
    """The three summary rows of the table as text (metric means per stage, EPDMS), and the failures."""
    rows = table.set_index("token")
    lines = [title] if title else []
    names = list(_SHORT)
    lines.append(f"{'':<30}" + "".join(f"{_SHORT[n]:>7}" for n in names) + f"{'EPDMS':>8}")
    for tok, suffix in zip(SUMMARY_TOKENS, ("one", "two", None)):
        r = rows.loc[tok]
        cells = []
        for n in names:
            v = r.get(f"{n}_stage_{suffix}", np.nan) if suffix else np.nan
            cells.append(f"{float(v):>7.3f}" if pd.notna(v) else f"{'':>7}")
        score = float(r["score"]) if pd.notna(r["score"]) else float("nan")
        lines.append(f"{tok:<30}" + "".join(cells) + f"{score:>8.4f}")
    is_tok = ~table["token"].isin(SUMMARY_TOKENS)
    n_fail = int((~table.loc[is_tok, "valid"].astype(bool)).sum())
    lines.append(f"valid: {int(is_tok.sum()) - n_fail} / {int(is_tok.sum())} frames")
    if not valid:
        lines.append(
            "pseudo closed-loop aggregation FAILED (summary rows valid=False; weights 1, scores without EC; "
            f"NAVSIM's script would stop here): {reason}"
        )
    if failures:
        lines.append(f"FAILED tokens ({len(failures)}):")
        lines += [f"  {f.token}: {f.error}" for f in failures]
    return "\n".join(lines) + "\n"
