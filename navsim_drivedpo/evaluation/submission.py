"""NAVSIM leaderboard submission pickles (v1.1 and v2): create, validate (``--check``), convert.

The file is what NAVSIM v1.1's ``run_create_submission_pickle.py`` writes with ``pickle.dump``: a dict
with exactly the keys ``team_name``, ``authors``, ``email``, ``institution``, ``country / region`` and
``predictions``, where ``predictions`` is a list with ONE dict ``{token: Trajectory}`` (token = the
current-frame token).  NAVSIM's ``run_pdm_score_from_submission.py`` asserts the list has length 1 and
fails unless every metric-cache token of the split is present, so we refuse to write an incomplete file.

NAVSIM v2 (tags v2.0 … v2.2) replaces ``predictions`` by ``first_stage_predictions`` and
``second_stage_predictions``, each a list with ONE dict ``{token: Trajectory}``: the first stage over the split's
original frames, the second over the synthetic second-stage frames of a two-stage split (navhard); a split without
a second stage has an empty second dict. Its ``run_pdm_score_from_submission.py`` asserts both lists have length 1.
:func:`submission_format` tells the two apart by their keys; ``--check`` validates either.

Pickles store classes by import path.  Inside a NAVSIM env, ``navsim_drivedpo.common.dataclasses`` *is*
NAVSIM's, so the file holds ``navsim.common.dataclasses.Trajectory`` + nuPlan ``TrajectorySampling`` and
loads wherever NAVSIM does.  Outside one, the file holds this package's stand-ins
(``navsim_drivedpo.common.dataclasses._Trajectory``): loading it then needs ``navsim_drivedpo`` importable.
Run ``drivedpo submit`` inside a NAVSIM env, or convert afterwards there with ``drivedpo submit --convert``.

The checks (``--check``, and the validation before every write) live in :mod:`.submission_check`; their public
names are re-exported here.
"""

from __future__ import annotations

import pickle
import traceback
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np

from .common import SceneEntry, atomic_write_bytes, atomic_write_text, read_token_file, select_scenes
from .safe_pickle import ForeignObject, class_path
from .submission_check import (
    _LIST_MAX,
    FORMATS,
    METADATA_KEYS,
    STAGE_KEYS,
    SUBMISSION_KEYS,
    SUBMISSION_KEYS_V2,
    CheckReport,
    SubmissionError,
    check_predictions,
    check_submission,
    check_submission_file,
    load_submission,
    submission_format,
)

# re-exported: the pose bounds and class paths of the checks, importable from here as before the split
from .submission_check import MAX_POSE_HEADING_RAD, MAX_POSE_XY_M, NAVSIM_TRAJECTORY, NUPLAN_SAMPLING  # noqa: F401

__all__ = [
    "SUBMISSION_KEYS",
    "SUBMISSION_KEYS_V2",
    "METADATA_KEYS",
    "submission_format",
    "SubmissionError",
    "CheckReport",
    "compute_predictions",
    "create_submission",
    "build_submission",
    "check_predictions",
    "check_submission",
    "check_submission_file",
    "write_submission",
    "load_submission",
    "convert_submission",
    "expected_tokens",
]


def expected_tokens(
    scenes: Optional[Union[str, Sequence[str]]] = None, split: Optional[str] = None, split_tokens: Optional[str] = None
) -> List[str]:
    """The split's full token set: ``split_tokens`` (one per line) if given, else the scene files' tokens."""
    if split_tokens:
        return read_token_file(split_tokens)
    if scenes is None:
        raise ValueError("expected tokens: give --split-tokens FILE or --scenes DIR")
    return [e.token for e in select_scenes(scenes, split)]


# ------------------------------------------------------------------------------------- creating
def _as_output_trajectory(traj: Any) -> Any:
    """The agent's Trajectory, rebuilt as ``common.dataclasses.Trajectory`` (NAVSIM's class when importable)
    when it is of another class (e.g. a stand-in produced outside NAVSIM's import)."""
    from ..common.dataclasses import Trajectory, TrajectorySampling

    if isinstance(traj, Trajectory) and isinstance(traj.trajectory_sampling, TrajectorySampling):
        return traj
    s = traj.trajectory_sampling
    return Trajectory(
        np.asarray(traj.poses), TrajectorySampling(num_poses=int(s.num_poses), interval_length=float(s.interval_length))
    )


def compute_predictions(agent: Any, entries: Sequence[SceneEntry], progress: bool = False):
    """``({token: Trajectory}, [(token, error, traceback)])`` over ``entries`` (``initialize()`` not called)."""
    from ..scenes.io import load_scene

    out: Dict[str, Any] = {}
    failures: List[tuple] = []
    it: Any = entries
    if progress:
        from tqdm import tqdm

        it = tqdm(entries, desc="predicting", unit="scene")
    for e in it:
        token = e.token
        try:
            record = load_scene(e.path)
            token = record.metric.token or token
            if record.scene is None:
                raise ValueError("the scene file holds no sensor Scene (metric-only scene): no AgentInput")
            init_tok = record.scene.scene_metadata.initial_token
            if init_tok != token:
                raise ValueError(f"scene initial_token {init_tok!r} differs from the metric token {token!r}")
            out[token] = _as_output_trajectory(agent.compute_trajectory(record.scene.get_agent_input()))
        except Exception as exc:
            failures.append((token, f"{type(exc).__name__}: {exc}", traceback.format_exc()))
    return out, failures


def build_submission(
    predictions: Dict[str, Any],
    team_name: str,
    authors: str,
    email: str,
    institution: str,
    country: str,
    navsim_format: str = "v1.1",
    second_stage: Optional[Dict[str, Any]] = None,
) -> Dict[str, Any]:
    """The dict NAVSIM writes (key order as NAVSIM's): v1.1 ``predictions``, or v2 ``first_stage_predictions``
    (= ``predictions``) and ``second_stage_predictions`` (= ``second_stage``, empty when None)."""
    if navsim_format not in FORMATS:
        raise ValueError(f"submission format {navsim_format!r} is not one of {list(FORMATS)}")
    if navsim_format == "v1.1" and second_stage:
        raise ValueError("a NAVSIM v1.1 submission has no second stage (use the v2 format)")
    sub = {
        "team_name": team_name,
        "authors": authors,
        "email": email,
        "institution": institution,
        "country / region": country,
    }
    if navsim_format == "v1.1":
        sub["predictions"] = [predictions]
    else:
        sub["first_stage_predictions"] = [predictions]
        sub["second_stage_predictions"] = [dict(second_stage or {})]
    return sub


def write_submission(
    path: str,
    submission: Dict[str, Any],
    expected: Optional[Iterable[str]] = None,
    expected_stage_two: Optional[Iterable[str]] = None,
) -> CheckReport:
    """Validate, then pickle atomically. Raises :class:`SubmissionError` (nothing written) on any problem."""
    exp = list(expected) if expected is not None else None
    report = check_submission(submission, exp, expected_stage_two)
    if not report.ok:
        if report.missing:
            atomic_write_text(path + ".missing_tokens.txt", "\n".join(report.missing) + "\n")
        raise SubmissionError(
            f"refusing to write {path}:\n"
            + "\n".join(f"  - {p}" for p in report.problems)
            + (
                f"\n  (all {len(report.missing)} missing tokens listed in {path}.missing_tokens.txt)"
                if report.missing
                else ""
            )
        )
    atomic_write_bytes(path, pickle.dumps(submission))
    return report


def create_submission(
    agent: Any,
    scenes: Union[str, Sequence[str]],
    out: str,
    *,
    team_name: str,
    authors: str,
    email: str,
    institution: str,
    country: str,
    split: Optional[str] = None,
    split_tokens: Optional[str] = None,
    initialize: bool = True,
    progress: bool = False,
    navsim_format: str = "v1.1",
    stage_two_scenes: Optional[Union[str, Sequence[str]]] = None,
    two_stage: Optional[str] = None,
) -> CheckReport:
    """NAVSIM's ``run_create_submission_pickle`` on our scene files, plus validation before writing.

    navsim_format ``v2`` writes NAVSIM v2's two-stage dict: the first stage over the split's scenes, the second
    over ``stage_two_scenes`` (scene files of the second-stage frames; None = a split without a second stage,
    written as an empty dict, as NAVSIM v2 does for navtest). ``two_stage``: a mapping file
    (``reactive_all_mapping``, evaluation/two_stage_mapping.py) instead: the first stage is every now / previous
    frame of the pairs with a frame in ``split`` (NAVSIM's ``tokens_stage_one``), the second every frame of their
    second-stage pairs (``reactive_tokens_stage_two``), all looked up in ``scenes`` (a two-stage suite)."""
    from ..agent.protocol import input_kind_of

    if input_kind_of(agent) != "agent_input":
        raise SubmissionError(
            f"a submission gets only the AgentInput: {type(agent).__name__} is privileged "
            f"(input_kind {input_kind_of(agent)!r}; NAVSIM's run_create_submission_pickle raises the same "
            "for requires_scene=True)"
        )
    if two_stage is not None:
        if navsim_format != "v2" or stage_two_scenes is not None or split_tokens:
            raise SubmissionError("--two-stage: needs --format v2, without --stage-two-scenes / --split-tokens")
        return _create_two_stage_submission(
            agent, scenes, out, two_stage, split, initialize, progress, team_name, authors, email, institution, country
        )
    entries = select_scenes(scenes, split)
    expected = expected_tokens(scenes, split, split_tokens)
    if not expected:
        raise SubmissionError(f"no tokens for split {split!r} in {scenes}" if split else f"no scene files in {scenes}")
    wanted = set(expected)
    entries = [e for e in entries if e.token in wanted]
    if initialize:
        agent.initialize()
    preds, failures = compute_predictions(agent, entries, progress=progress)
    second: Optional[Dict[str, Any]] = None
    expected_two: Optional[List[str]] = None
    if stage_two_scenes is not None:
        if navsim_format != "v2":
            raise SubmissionError("second-stage scenes need the NAVSIM v2 submission format (--format v2)")
        entries_two = select_scenes(stage_two_scenes, None)
        expected_two = [e.token for e in entries_two]
        second, failures_two = compute_predictions(agent, entries_two, progress=progress)
        failures += failures_two
    sub = build_submission(preds, team_name, authors, email, institution, country, navsim_format, second)
    try:
        report = write_submission(out, sub, expected, expected_two)
    except SubmissionError as e:
        if failures:
            msg = "\n".join(f"  {t}: {err}" for t, err, _ in failures[:_LIST_MAX])
            more = f"\n  ... (+{len(failures) - _LIST_MAX} more)" if len(failures) > _LIST_MAX else ""
            raise SubmissionError(f"{e}\nthe agent failed on {len(failures)} tokens:\n{msg}{more}") from None
        raise
    return report


def two_stage_tokens(
    scenes: Union[str, Sequence[str]], mapping_path: str, split: Optional[str] = None, strict: bool = False
) -> Tuple[List[str], List[str], Dict[str, Any]]:
    """(first-stage tokens, second-stage tokens, token -> SceneEntry) of a two-stage split: the pairs of the
    mapping file with a now or previous frame in ``split`` (all pairs when None), NAVSIM's ``tokens_stage_one`` /
    ``reactive_tokens_stage_two``; every token must have a scene file in ``scenes``."""
    from .two_stage_mapping import resolve_frames

    try:
        _, stage, index = resolve_frames(scenes, mapping_path, split, strict=strict)  # left-out pairs: named
    except ValueError as e:
        raise SubmissionError(str(e)) from None
    one = [t for t, s in stage.items() if s == "original"]
    two = [t for t, s in stage.items() if s == "synthetic"]
    return one, two, index


def _create_two_stage_submission(
    agent: Any,
    scenes: Union[str, Sequence[str]],
    out: str,
    mapping_path: str,
    split: Optional[str],
    initialize: bool,
    progress: bool,
    *meta: str,
) -> CheckReport:
    """The v2 submission of a two-stage split given by its mapping file (see :func:`create_submission`)."""
    one, two, index = two_stage_tokens(scenes, mapping_path, split)
    if initialize:
        agent.initialize()
    preds, failures = compute_predictions(agent, [index[t] for t in one], progress=progress)
    second, failures_two = compute_predictions(agent, [index[t] for t in two], progress=progress)
    failures += failures_two
    sub = build_submission(preds, *meta, "v2", second)
    try:
        return write_submission(out, sub, one, two)
    except SubmissionError as e:
        if failures:
            msg = "\n".join(f"  {t}: {err}" for t, err, _ in failures[:_LIST_MAX])
            raise SubmissionError(f"{e}\nthe agent failed on {len(failures)} tokens:\n{msg}") from None
        raise


# --------------------------------------------------------------------------------- load / convert
def convert_submission(path_in: str, path_out: str) -> CheckReport:
    """Re-pickle a submission with NAVSIM's ``Trajectory`` / nuPlan ``TrajectorySampling`` (needs a NAVSIM env)."""
    from ..common import dataclasses as nd

    if not nd.USING_NAVSIM:
        raise SubmissionError(
            "--convert needs NAVSIM v1.1 + nuPlan importable (and DRIVEDPO_NO_NAVSIM unset): "
            "run it inside the NAVSIM environment"
        )
    sub = load_submission(path_in)
    report = check_submission(sub)
    if not report.ok:
        raise SubmissionError(
            f"{path_in} is not a valid submission:\n" + "\n".join(f"  - {p}" for p in report.problems)
        )
    keys = STAGE_KEYS if submission_format(sub) == "v2" else ("predictions",)
    for key in keys:
        for preds in sub[key]:
            for token, traj in list(preds.items()):
                if isinstance(traj, ForeignObject):
                    raise SubmissionError(f"{path_in}: {token} holds {class_path(traj)}, which is not importable here")
                preds[token] = _as_output_trajectory(traj)
    return write_submission(path_out, sub)
