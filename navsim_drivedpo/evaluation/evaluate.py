"""PDM-score an agent on scene files, with NAVSIM v1.1 ``run_pdm_score.py``'s table.

For every scene: ``AgentInput`` (``scene.get_agent_input()``) -> ``agent.compute_trajectory`` -> a scorer
object (``scoring.scorer.Scorer``; default our NAVSIM-v1.1-exact ``scoring.pdm_scorer.PDM_SCORER``, the interval
taken from the trajectory's ``trajectory_sampling``) -> one row with the columns of the scorer's ``metric_set``, in
NAVSIM's order::

    token, valid, no_at_fault_collisions, drivable_area_compliance, ego_progress,
    time_to_collision_within_bound, comfort, driving_direction_compliance, score

plus ``family`` (the scenario family; empty for the average row).  With ``metric_set="v2"`` (or
``scorer=EPDM_SCORER``) the scorer is our NAVSIM-v2.2-exact EPDMS scorer (``scoring.v2.EPDM_SCORER``, one stage,
log replay) and the columns are those of NAVSIM v2's ``run_pdm_score_one_stage.py``::

    token, valid, no_at_fault_collisions, drivable_area_compliance, driving_direction_compliance,
    traffic_light_compliance, ego_progress, time_to_collision_within_bound, lane_keeping, history_comfort,
    two_frame_extended_comfort, score

with the average row called ``average_all_frames`` as there (EC is NaN for a scene without a previous frame and
then left out of its score and of the average, as NAVSIM does).  As in NAVSIM, any exception (loading,
agent, scoring) gives a row with ``valid=False`` and NaN metrics, the run goes on, and the final
``average`` row is the column mean with ``skipna=True`` (failed tokens are excluded, not counted as 0)
with ``valid = all(valid)``.  Unlike NAVSIM, failures are never only printed: they are counted, listed
in the summary and written with their tracebacks to ``failures.json``.

Agent protocol (:mod:`navsim_drivedpo.agent.protocol`): ``name()``, ``initialize()`` and
``compute_trajectory``, called by :func:`call_agent` according to the agent's ``input_kind``:
``"agent_input"`` -> ``compute_trajectory(agent_input)``; ``"scene"`` -> ``compute_trajectory(agent_input,
scene)`` (NAVSIM's ``HumanAgent``); ``"metric_scene"`` -> ``compute_trajectory(agent_input, metric_scene)``
with the :class:`~navsim_drivedpo.scenes.metric_scene.MetricScene` (PDM-Closed).  A privileged agent's
``fallback_input_kind = "metric_scene"`` gets the MetricScene when the file holds no sensor Scene (imported
metric-only scenes; ``agent_input`` is then None).  Agents written against NAVSIM alone (no ``input_kind``)
are dispatched on NAVSIM's ``requires_scene``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import pandas as pd

from ..scoring.metric_sets import DEFAULT_METRIC_SET, METRIC_SETS
from ..scoring.metric_sets import V1_1 as _V1_1
from ..scoring.metric_sets import V2 as _V2
from .common import SceneEntry, atomic_write_text, resolve_scorer, select_scenes

__all__ = [
    "NAVSIM_COLUMNS",
    "METRIC_COLUMNS",
    "COLUMNS",
    "SHORT_NAMES",
    "Failure",
    "evaluate_agent",
    "evaluate_records",
    "trajectory_array",
    "score_trajectory",
    "call_agent",
    "summarize",
    "format_summary",
    "read_scores_csv",
]

#: NAVSIM v1.1 ``run_pdm_score.py`` metric columns (the PDMResults fields, then score) and the v2 one-stage ones
#: (PDMResults, EC, score), from the one home of the metric sets (``scoring.metric_sets``)
METRIC_COLUMNS = list(_V1_1.navsim_columns)
NAVSIM_COLUMNS = ["token", "valid"] + METRIC_COLUMNS  # run_pdm_score.py: asdict(PDMResults) after token, valid
COLUMNS = NAVSIM_COLUMNS + ["family"]
#: NAVSIM column -> table label (NC, ..., PDMS / EPDMS)
SHORT_NAMES = _V1_1.column_short_names
METRIC_COLUMNS_V2 = list(_V2.navsim_columns)
NAVSIM_COLUMNS_V2 = ["token", "valid"] + METRIC_COLUMNS_V2
SHORT_NAMES_V2 = _V2.column_short_names


@dataclass(frozen=True)
class TableSpec:
    """The evaluation table of one metric set: metric columns, short names, name of the average row."""

    metric_set: str
    metric_columns: List[str]
    short_names: Dict[str, str]
    from_scorer: Dict[str, str]
    average_token: str

    @property
    def navsim_columns(self) -> List[str]:
        return ["token", "valid"] + self.metric_columns

    @property
    def columns(self) -> List[str]:
        return self.navsim_columns + ["family"]


TABLES = {
    ms.name: TableSpec(ms.name, list(ms.navsim_columns), ms.column_short_names, ms.field_of_column, ms.average_row)
    for ms in METRIC_SETS.values()
}
#: the rows that are aggregates, not tokens (both sets')
AVERAGE_TOKENS = tuple(ms.average_row for ms in METRIC_SETS.values())


def table_spec(metric_set: Any = None) -> TableSpec:
    """The :class:`TableSpec` of a metric set (``v1.1`` default, ``v2``)."""
    from ..scoring.metric_sets import get_metric_set

    return TABLES[get_metric_set(metric_set).name]


CSV_NAME = "pdm_scores.csv"
FAILURES_NAME = "failures.json"
SUMMARY_NAME = "summary.txt"


@dataclass
class Failure:
    token: str
    file: str
    error: str
    traceback: str


def trajectory_array(trajectory: Any) -> Tuple[np.ndarray, float]:
    """``(poses (T, 3) float64, interval [s])`` of a NAVSIM ``Trajectory``, checked like NAVSIM's constructor
    (poses (num_poses, 3) matching the sampling) plus finiteness."""
    if not hasattr(trajectory, "poses") or not hasattr(trajectory, "trajectory_sampling"):
        raise TypeError(f"expected a Trajectory (poses, trajectory_sampling), got {type(trajectory).__name__}")
    poses = np.asarray(trajectory.poses)
    samp = trajectory.trajectory_sampling
    n = getattr(samp, "num_poses", None)
    dt = getattr(samp, "interval_length", None)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"trajectory poses: expected shape (num_poses, 3), got {poses.shape}")
    if n is None or poses.shape[0] != int(n):
        raise ValueError(f"trajectory poses: {poses.shape[0]} poses, the sampling says num_poses={n}")
    if dt is None or not (float(dt) > 0 and math.isfinite(float(dt))):
        raise ValueError(f"trajectory sampling: interval_length must be a positive number, got {dt!r}")
    if poses.dtype.kind not in "fiu":
        raise ValueError(f"trajectory poses: numeric array expected, got dtype {poses.dtype}")
    if not np.all(np.isfinite(poses)):
        bad = np.argwhere(~np.isfinite(poses))[0]
        raise ValueError(f"trajectory poses: non-finite value (NaN/inf) at pose {int(bad[0])}, column {int(bad[1])}")
    return poses.astype(np.float64), float(dt)


def score_trajectory(metric_scene: Any, trajectory: Any, scorer: Any = None) -> Dict[str, float]:
    """NAVSIM's metric columns for one trajectory on one metric scene, scored with ``scorer`` (a
    ``scoring.scorer.Scorer``, or a metric-set name: :func:`~.common.resolve_scorer`; default NAVSIM v1.1 PDMS;
    ``EPDM_SCORER``: v2 EPDMS one stage); the columns are those of the scorer's ``metric_set``."""
    scorer = resolve_scorer(scorer)
    spec = table_spec(scorer.metric_set)
    poses, dt = trajectory_array(trajectory)
    s = scorer.score(metric_scene, poses[None], dt)
    return {col: float(getattr(s, key)[0]) for col, key in spec.from_scorer.items()}


def call_agent(agent: Any, record: Any) -> Any:
    """``agent.compute_trajectory`` with the inputs of the agent's ``input_kind`` (see the module docstring)."""
    from ..agent.protocol import fallback_input_kind_of, input_kind_of

    scene = record.scene
    agent_input = scene.get_agent_input() if scene is not None else None
    kind = input_kind_of(agent)
    if kind == "scene" and scene is None:
        if fallback_input_kind_of(agent) != "metric_scene":
            raise ValueError("the scene file holds no sensor Scene (metric-only scene); this agent needs one")
        kind = "metric_scene"
    if kind == "metric_scene":
        return agent.compute_trajectory(agent_input, record.metric)
    if kind == "scene":
        return agent.compute_trajectory(agent_input, scene)
    if agent_input is None:
        raise ValueError("the scene file holds no sensor Scene (metric-only scene): no AgentInput to give the agent")
    return agent.compute_trajectory(agent_input)


def _nan_row(token: str, family: Optional[str], spec: Optional[TableSpec] = None) -> Dict[str, Any]:
    spec = spec or TABLES["v1.1"]
    row: Dict[str, Any] = {"token": token, "valid": False}
    row.update({c: float("nan") for c in spec.metric_columns})
    row["family"] = family or ""
    return row


def _table(rows: List[Dict[str, Any]], spec: Optional[TableSpec] = None) -> pd.DataFrame:
    spec = spec or TABLES["v1.1"]
    df = pd.DataFrame(rows, columns=spec.columns)
    df["valid"] = df["valid"].astype(bool)
    for c in spec.metric_columns:
        df[c] = df[c].astype(float)
    avg: Dict[str, Any] = {c: df[c].mean(skipna=True) for c in spec.metric_columns}  # NaN when no row is valid
    avg.update(token=spec.average_token, valid=bool(df["valid"].all()), family="")
    df.loc[len(df)] = avg
    df["valid"] = df["valid"].astype(bool)
    return df


def evaluate_records(
    agent: Any, entries: Sequence[SceneEntry], progress: bool = False, metric_set: Any = None, scorer: Any = None
) -> Tuple[pd.DataFrame, List[Failure]]:
    """Rows (with the average row) and failures; no files written, ``initialize()`` not called. ``scorer``: the
    scorer object (:func:`~.common.resolve_scorer`; None: the one of ``metric_set``)."""
    from ..scenes.io import load_scene

    scorer = resolve_scorer(scorer, metric_set)
    spec = table_spec(scorer.metric_set)
    rows: List[Dict[str, Any]] = []
    failures: List[Failure] = []
    no_history: List[str] = []
    it: Any = entries
    if progress:
        from tqdm import tqdm

        it = tqdm(entries, desc=f"evaluating {_agent_name(agent)}", unit="scene")
    for e in it:
        token, family = e.token, e.family
        try:
            record = load_scene(e.path)
            token = record.metric.token or token
            family = family or record.metric.family
            row = {"token": token, "valid": True}
            row.update(score_trajectory(record.metric, call_agent(agent, record), scorer))
            row["family"] = family or ""
            rows.append(row)
            if spec.metric_set == "v2" and not has_ego_history(record.metric):
                no_history.append(token)
        except Exception as exc:  # NAVSIM: any exception -> valid=False, the run goes on
            failures.append(Failure(token, e.path, f"{type(exc).__name__}: {exc}", traceback.format_exc()))
            rows.append(_nan_row(token, family, spec))
    table = _table(rows, spec)
    table.attrs["no_ego_history"] = no_history
    table.attrs["scorer_version"] = scorer.version
    return table, failures


def has_ego_history(metric_scene: Any) -> bool:
    """True when the scene carries the ego's past (a ``navsim_v2`` block with at least two history states): without
    it NAVSIM v2's history comfort (HC) sees the candidate alone (HC = 1 for most candidates)."""
    v2 = getattr(metric_scene, "v2", None)
    return v2 is not None and len(getattr(v2, "ego_history", ())) >= 2


def no_history_note(tokens: Sequence[str], total: int) -> str:
    """The one line that names the scenes whose EPDMS was computed without ego history."""
    names = ", ".join(tokens[:5]) + (" ..." if len(tokens) > 5 else "")
    return (
        f"EPDMS of {len(tokens)} of {total} scenes computed without ego history (no navsim_v2 block: history "
        f"comfort sees the candidate alone): {names}"
    )


def _agent_name(agent: Any) -> str:
    try:
        return str(agent.name())
    except Exception:
        return type(agent).__name__


def evaluate_agent(
    agent: Any,
    scene_files: Union[str, Sequence[str]],
    out_dir: str,
    split: Optional[str] = None,
    *,
    initialize: bool = True,
    csv_name: str = CSV_NAME,
    progress: bool = False,
    verbose: bool = True,
    metric_set: Any = None,
    scorer: Any = None,
) -> pd.DataFrame:
    """PDM-score ``agent`` on ``scene_files`` (a scene directory or a list of ``*.scene.npz``) and write
    ``out_dir/pdm_scores.csv`` (NAVSIM's columns + family, the ``average`` row last, written like NAVSIM's
    ``DataFrame.to_csv`` with its index column), ``failures.json`` and ``summary.txt`` (all atomically).

    Calls ``agent.initialize()`` first (as NAVSIM's ``run_pdm_score`` does) unless ``initialize=False``.
    ``scorer``: the scorer object (``scoring.scorer.Scorer``; its ``metric_set`` picks the columns), or None for
    the one of ``metric_set`` (``"v1.1"`` default; ``"v2"``: NAVSIM v2's EPDMS and its one-stage columns, module
    docstring). Returns the table; ``df.attrs`` holds ``failures`` (list of dicts), ``csv_path``, ``agent``,
    ``seconds``, ``metric_set`` and ``scorer_version``.
    """
    entries = select_scenes(scene_files, split)
    if not entries:
        where = scene_files if isinstance(scene_files, str) else f"{len(scene_files)} given files"
        raise ValueError(f"no scene files to evaluate in {where}" + (f" for split '{split}'" if split else ""))
    t0 = time.perf_counter()
    scorer = resolve_scorer(scorer, metric_set)
    if initialize:
        agent.initialize()
    df, failures = evaluate_records(agent, entries, progress=progress, scorer=scorer)
    seconds = time.perf_counter() - t0
    text = format_summary(
        df, failures, title=f"{_agent_name(agent)} on {len(entries)} scenes" + (f" (split {split})" if split else "")
    )
    no_history = df.attrs.get("no_ego_history") or []
    if no_history:  # never silent: one warning per run, and the summary records it
        note = no_history_note(no_history, len(entries))
        print(f"warning: {note}", file=sys.stderr)
        text += f"note: {note}\n"
    write_run_files(out_dir, df, failures, text, agent, seconds, csv_name, verbose)
    df.attrs.update(metric_set=scorer.metric_set, scorer_version=scorer.version)
    return df


def write_run_files(
    out_dir: str,
    df: pd.DataFrame,
    failures: Sequence[Failure],
    summary: str,
    agent: Any,
    seconds: float,
    csv_name: str = CSV_NAME,
    verbose: bool = True,
) -> str:
    """An evaluation run's files in ``out_dir``, each written atomically: the CSV (``DataFrame.to_csv``, NAVSIM's
    index column), ``failures.json`` and ``summary.txt`` (``summary`` + the CSV path and time, also printed when
    ``verbose``); ``df.attrs`` gets failures, csv_path, agent, seconds. Returns the CSV path."""
    os.makedirs(out_dir, exist_ok=True)
    csv_path = os.path.join(out_dir, csv_name)
    atomic_write_text(csv_path, df.to_csv())
    atomic_write_text(os.path.join(out_dir, FAILURES_NAME), json.dumps([asdict(f) for f in failures], indent=1))
    text = summary + f"\nscores: {csv_path}  ({seconds:.1f} s)\n"
    atomic_write_text(os.path.join(out_dir, SUMMARY_NAME), text)
    if verbose:
        print(text, end="")
    df.attrs.update(
        failures=[asdict(f) for f in failures], csv_path=csv_path, agent=_agent_name(agent), seconds=seconds
    )
    return csv_path


def csv_metric_set(df: pd.DataFrame) -> str:
    """The metric set of a score table: a set other than the default v1.1 when the table has a column only that set
    has (v2: ``lane_keeping``, ...) and none only another set has (v1.1: ``comfort``); else ``"v1.1"``."""
    cols = set(df.columns)
    for ms in METRIC_SETS.values():
        others = set().union(*(o.navsim_columns for o in METRIC_SETS.values() if o is not ms)) - set(ms.navsim_columns)
        own = set(ms.navsim_columns) - set().union(*(o.navsim_columns for o in METRIC_SETS.values() if o is not ms))
        if ms.name != DEFAULT_METRIC_SET and own & cols and not others & cols:
            return ms.name
    return DEFAULT_METRIC_SET


def read_scores_csv(path: str) -> pd.DataFrame:
    """An evaluation CSV (ours or NAVSIM's ``run_pdm_score`` output; v1.1 or v2 one-stage columns), index column
    dropped; ``df.attrs["metric_set"]`` says which."""
    df = pd.read_csv(path)
    unnamed = [c for c in df.columns if str(c).startswith("Unnamed")]
    df = df.drop(columns=unnamed)
    spec = TABLES[csv_metric_set(df)]
    missing = [c for c in spec.navsim_columns if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: not a PDM score CSV (missing columns {missing})")
    df.attrs["metric_set"] = spec.metric_set
    if df["valid"].dtype != bool:
        df["valid"] = df["valid"].astype(str).str.lower().isin(["true", "1"])
    return df


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """Per-family and overall counts and mean metrics of the valid rows (the average row ignored)."""
    spec = TABLES[csv_metric_set(df)]
    rows = df[~df["token"].isin(AVERAGE_TOKENS)]
    fam = rows["family"].fillna("").astype(str) if "family" in rows else pd.Series([""] * len(rows), index=rows.index)

    def one(sub: pd.DataFrame) -> Dict[str, Any]:
        out: Dict[str, Any] = {"n": len(sub), "failed": int((~sub["valid"]).sum())}
        for c in spec.metric_columns:
            out[spec.short_names[c]] = sub.loc[sub["valid"], c].mean()
        return out

    table = {"all": one(rows)}
    for f in sorted(set(fam) - {""}):
        table[f] = one(rows[fam == f])
    return pd.DataFrame.from_dict(table, orient="index")


def format_summary(df: pd.DataFrame, failures: Optional[List[Failure]] = None, title: str = "") -> str:
    s = summarize(df)
    spec = TABLES[csv_metric_set(df)]
    short = spec.short_names
    cols = ["n", "failed"] + [short[c] for c in spec.metric_columns]
    width = max([len("family")] + [len(str(i)) for i in s.index])
    lines = []
    if title:
        lines.append(title)
    lines.append(f"{'family':<{width}}" + "".join(f"{c:>7}" for c in cols))
    for name, r in s.iterrows():
        cells = [f"{int(r['n']):>7d}", f"{int(r['failed']):>7d}"]
        cells += [f"{r[short[c]]:>7.3f}" if np.isfinite(r[short[c]]) else f"{'nan':>7}" for c in spec.metric_columns]
        lines.append(f"{str(name):<{width}}" + "".join(cells))
    is_row = ~df["token"].isin(AVERAGE_TOKENS)
    n_fail = int((~df.loc[is_row, "valid"]).sum())
    n = int(is_row.sum())
    lines.append(
        f"valid: {n - n_fail} / {n}; {short['score']} (mean score of valid rows) = "
        + (f"{df.loc[df['token'] == spec.average_token, 'score'].iloc[0]:.4f}" if n - n_fail else "nan")
    )
    if n_fail:
        lines.append(f"FAILED tokens ({n_fail}, excluded from the average):")
        if failures:
            for f in failures:
                lines.append(f"  {f.token}: {f.error}")
        else:
            for t in df.loc[is_row & ~df["valid"], "token"]:
                lines.append(f"  {t}")
    return "\n".join(lines) + "\n"
