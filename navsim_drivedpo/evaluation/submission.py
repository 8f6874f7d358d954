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
"""

from __future__ import annotations

import math
import os
import pickle
import traceback
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np

from .common import SceneEntry, atomic_write_bytes, atomic_write_text, duplicates, read_token_file, select_scenes
from .safe_pickle import ForeignObject, class_path, safe_load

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

METADATA_KEYS = ("team_name", "authors", "email", "institution", "country / region")
SUBMISSION_KEYS = METADATA_KEYS + ("predictions",)
#: NAVSIM v2's prediction keys (first stage: the split's frames; second stage: synthetic frames of two-stage splits)
STAGE_KEYS = ("first_stage_predictions", "second_stage_predictions")
SUBMISSION_KEYS_V2 = METADATA_KEYS + STAGE_KEYS
#: submission formats: NAVSIM v1.1 (``predictions``) and NAVSIM v2 (two stages)
FORMATS = ("v1.1", "v2")
NAVSIM_TRAJECTORY = "navsim.common.dataclasses.Trajectory"
NUPLAN_SAMPLING = "nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling"
_LIST_MAX = 20


class SubmissionError(ValueError):
    """A submission that NAVSIM's server would reject (the message lists every problem)."""


@dataclass
class CheckReport:
    problems: List[str] = field(default_factory=list)  # the file would be rejected / mis-scored
    warnings: List[str] = field(default_factory=list)  # loadable, but worth knowing
    num_tokens: int = 0
    num_tokens_stage_two: int = 0  # v2: the second stage's predicted tokens
    class_paths: List[str] = field(default_factory=list)
    missing: List[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def format(self) -> str:
        lines = [
            f"{'OK' if self.ok else 'INVALID'}: {self.num_tokens} predicted tokens"
            + (f" + {self.num_tokens_stage_two} second-stage" if self.num_tokens_stage_two else "")
            + f"; trajectory classes: {', '.join(self.class_paths) or '-'}"
        ]
        lines += [f"  problem: {p}" for p in self.problems]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _short_list(items: Sequence[str]) -> str:
    head = ", ".join(items[:_LIST_MAX])
    return head + (f", ... (+{len(items) - _LIST_MAX} more)" if len(items) > _LIST_MAX else "")


def expected_tokens(
    scenes: Optional[Union[str, Sequence[str]]] = None, split: Optional[str] = None, split_tokens: Optional[str] = None
) -> List[str]:
    """The split's full token set: ``split_tokens`` (one per line) if given, else the scene files' tokens."""
    if split_tokens:
        return read_token_file(split_tokens)
    if scenes is None:
        raise ValueError("expected tokens: give --split-tokens FILE or --scenes DIR")
    return [e.token for e in select_scenes(scenes, split)]


# ------------------------------------------------------------------------------------- checking
def _check_trajectory(token: str, traj: Any, report: CheckReport) -> None:
    cp = class_path(traj)
    if cp not in report.class_paths:
        report.class_paths.append(cp)
    poses = getattr(traj, "poses", None)
    samp = getattr(traj, "trajectory_sampling", None)
    if poses is None or samp is None:
        report.problems.append(f"{token}: {cp} is not a Trajectory (needs poses and trajectory_sampling)")
        return
    scp = class_path(samp)
    if scp not in report.class_paths:
        report.class_paths.append(scp)
    if not isinstance(poses, np.ndarray) or poses.dtype.kind not in "fiu":
        report.problems.append(f"{token}: poses must be a numeric numpy array, got {type(poses).__name__}")
        return
    n = getattr(samp, "num_poses", None)
    dt = getattr(samp, "interval_length", None)
    th = getattr(samp, "time_horizon", None)
    if poses.ndim != 2 or poses.shape[1] != 3:
        report.problems.append(f"{token}: poses shape {poses.shape}, expected (num_poses, 3)")
        return
    if not isinstance(n, (int, np.integer)) or poses.shape[0] != int(n):
        report.problems.append(f"{token}: {poses.shape[0]} poses but trajectory_sampling.num_poses = {n!r}")
        return
    try:
        dtf, thf = float(dt), float(th)
    except (TypeError, ValueError):
        report.problems.append(
            f"{token}: trajectory_sampling interval_length / time_horizon not numbers ({dt!r}, {th!r})"
        )
        return
    if not (dtf > 0 and math.isfinite(dtf)) or not math.isclose(int(n) * dtf, thf, rel_tol=1e-6, abs_tol=1e-9):
        report.problems.append(
            f"{token}: inconsistent trajectory_sampling (num_poses {n}, interval {dt}, horizon {th})"
        )
        return
    if not np.all(np.isfinite(poses)):
        bad = np.argwhere(~np.isfinite(poses))[0]
        report.problems.append(f"{token}: non-finite pose value (NaN/inf) at pose {int(bad[0])}, column {int(bad[1])}")
        return
    over = np.abs(poses.astype(np.float64)) > np.array([MAX_POSE_XY_M, MAX_POSE_XY_M, MAX_POSE_HEADING_RAD])
    if over.any():
        i, j = (int(v) for v in np.argwhere(over)[0])
        lim = MAX_POSE_HEADING_RAD if j == 2 else MAX_POSE_XY_M
        report.problems.append(
            f"{token}: pose {i}, column {j} is {float(poses[i, j]):g}, beyond +-{lim:g} "
            f"({'rad' if j == 2 else 'm from the ego: no trajectory of a few seconds gets there'})"
        )


#: bounds of a submitted pose (ego frame): x / y within 100 km of the ego (4 s at the scene limit of 1000 m/s is
#: 4 km), heading within the scene format's heading bound (``scenes.limits.MAX_HEADING``, 1e4 rad)
MAX_POSE_XY_M = 1e5
MAX_POSE_HEADING_RAD = 1e4


def check_predictions(
    predictions: Any, expected: Optional[Iterable[str]] = None, report: Optional[CheckReport] = None
) -> CheckReport:
    """Check one ``{token: Trajectory}`` dict (shapes, finiteness, sampling) and, given ``expected``, completeness."""
    report = report if report is not None else CheckReport()
    if not isinstance(predictions, dict):
        report.problems.append(
            f"predictions entry must be a dict token -> Trajectory, got {type(predictions).__name__}"
        )
        return report
    bad_keys = [repr(k) for k in predictions if not isinstance(k, str)]
    if bad_keys:
        report.problems.append(f"non-string tokens: {_short_list(bad_keys)}")
    for token, traj in predictions.items():
        _check_trajectory(str(token), traj, report)
    report.num_tokens = max(report.num_tokens, len(predictions))
    if expected is not None:
        exp = list(expected)
        dup = duplicates(exp)
        if dup:
            report.warnings.append(f"the expected token list repeats {len(dup)} tokens: {_short_list(dup)}")
        missing = sorted(set(exp) - set(predictions))
        extra = sorted(set(predictions) - set(exp))
        if missing:
            report.missing = missing
            report.problems.append(f"missing {len(missing)} of {len(set(exp))} split tokens: {_short_list(missing)}")
        if extra:
            report.warnings.append(
                f"{len(extra)} predicted tokens are not in the split (ignored by NAVSIM's scoring; "
                f"run_merge_submission_pickles asserts equality): {_short_list(extra)}"
            )
    return report


def submission_format(sub: Any) -> str:
    """``"v2"`` when the dict has one of NAVSIM v2's stage keys, else ``"v1.1"``."""
    return "v2" if isinstance(sub, dict) and any(k in sub for k in STAGE_KEYS) else "v1.1"


def _check_prediction_list(
    sub: Dict[str, Any], key: str, expected: Optional[List[str]], report: CheckReport, navsim: str
) -> None:
    """One ``[{token: Trajectory}]`` entry of a submission (``predictions`` or a v2 stage)."""
    preds = sub.get(key)
    if key not in sub:
        return
    if not isinstance(preds, list) or not preds:
        report.problems.append(
            f"'{key}' must be a non-empty list of dicts (NAVSIM writes [{{token: Trajectory}}]), got "
            f"{type(preds).__name__}"
        )
        return
    if len(preds) > 1:
        report.warnings.append(
            f"'{key}' holds {len(preds)} dicts (a merged multi-seed file); NAVSIM {navsim}'s "
            "run_pdm_score_from_submission.py asserts exactly one"
        )
    for i, p in enumerate(preds):
        sub_report = check_predictions(p, expected)
        pre = f"{key}[{i}]: " if len(preds) > 1 or key != "predictions" else ""
        report.problems += [pre + x for x in sub_report.problems]
        report.warnings += [pre + x for x in sub_report.warnings if pre + x not in report.warnings]
        if key != STAGE_KEYS[1]:  # num_tokens counts the split's (first-stage) predictions
            report.num_tokens = max(report.num_tokens, sub_report.num_tokens)
        else:
            report.num_tokens_stage_two = max(report.num_tokens_stage_two, sub_report.num_tokens)
        report.class_paths += [c for c in sub_report.class_paths if c not in report.class_paths]
        report.missing = sorted(set(report.missing) | set(sub_report.missing))


def check_submission(
    sub: Any, expected: Optional[Iterable[str]] = None, expected_stage_two: Optional[Iterable[str]] = None
) -> CheckReport:
    """Everything NAVSIM's submission scripts rely on: exact keys, metadata, one predictions dict per entry.

    The format (v1.1 ``predictions`` or v2 ``first_stage_predictions`` + ``second_stage_predictions``) is read
    from the keys (:func:`submission_format`). ``expected``: the split's tokens (v2: the first stage's);
    ``expected_stage_two``: v2's second-stage tokens (navhard's synthetic frames), checked when given."""
    report = CheckReport()
    if not isinstance(sub, dict):
        report.problems.append(f"a submission is a dict, got {type(sub).__name__}")
        return report
    fmt = submission_format(sub)
    keys = SUBMISSION_KEYS_V2 if fmt == "v2" else SUBMISSION_KEYS
    navsim = "v2" if fmt == "v2" else "v1.1"
    missing = [k for k in keys if k not in sub]
    extra = [k for k in sub if k not in keys]
    if missing:
        report.problems.append(
            f"missing keys {missing} (NAVSIM {navsim}'s keys: {list(keys)}; note 'country / region')"
        )
    if extra:
        why = " (a mix of v1.1 'predictions' and v2 stage keys)" if fmt == "v2" and "predictions" in extra else ""
        report.problems.append(f"unexpected keys {extra}{why} (NAVSIM {navsim}'s keys: {list(keys)})")
    for k in METADATA_KEYS:
        if k in sub and (not isinstance(sub[k], str) or not sub[k].strip() or sub[k].strip() == "???"):
            report.problems.append(f"'{k}' must be a non-empty string, got {sub[k]!r}")
    exp = list(expected) if expected is not None else None
    if fmt == "v1.1":
        _check_prediction_list(sub, "predictions", exp, report, navsim)
    else:
        _check_prediction_list(sub, STAGE_KEYS[0], exp, report, navsim)
        exp2 = list(expected_stage_two) if expected_stage_two is not None else None
        second = sub.get(STAGE_KEYS[1])
        if isinstance(second, list) and second and isinstance(second[0], dict):
            if exp2 is None and second[0]:
                report.warnings.append("second-stage completeness not checked (give --stage-two-tokens FILE)")
            if exp2 is not None or second[0]:
                _check_prediction_list(sub, STAGE_KEYS[1], exp2, report, navsim)
        elif STAGE_KEYS[1] in sub:
            report.problems.append(
                f"'{STAGE_KEYS[1]}' must be a list with one dict token -> Trajectory (empty {{}} for a split "
                f"without a second stage), got {type(second).__name__}"
            )
    foreign = [c for c in report.class_paths if c.startswith("navsim_drivedpo.")]
    if foreign:
        report.warnings.append(
            f"trajectories are this package's stand-ins ({', '.join(foreign)}): loading the file needs "
            "navsim_drivedpo importable; for the leaderboard convert inside a NAVSIM env "
            "(drivedpo submit --convert FILE --out FILE) or create it there"
        )
    if expected is None:
        report.warnings.append("token completeness not checked (give --split-tokens FILE or --scenes DIR)")
    return report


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
def load_submission(path: str) -> Any:
    """Unpickle with the restricted unpickler (:mod:`.safe_pickle`): refuses any non-trajectory global."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: submission file not found")
    return safe_load(path)


def check_submission_file(
    path: str, expected: Optional[Iterable[str]] = None, expected_stage_two: Optional[Iterable[str]] = None
) -> CheckReport:
    try:
        sub = load_submission(path)
    except pickle.UnpicklingError as e:
        return CheckReport(problems=[f"{path}: {e}"])
    except (EOFError, ValueError, TypeError, AttributeError, ImportError, IndexError) as e:
        return CheckReport(problems=[f"{path}: not a readable pickle ({type(e).__name__}: {e})"])
    return check_submission(sub, expected, expected_stage_two)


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
