"""Validation of NAVSIM leaderboard submission dicts and files (v1.1 and v2): ``drivedpo submit --check``.

What NAVSIM's submission scripts rely on (exact keys, metadata strings, one ``{token: Trajectory}`` dict per
prediction entry, sane trajectories, a complete token set); the file format is described in
:mod:`.submission`, which re-exports every public name here.
"""

from __future__ import annotations

import math
import os
import pickle
from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, List, Optional, Sequence

import numpy as np

from .common import duplicates
from .safe_pickle import class_path, safe_load

__all__ = [
    "SUBMISSION_KEYS",
    "SUBMISSION_KEYS_V2",
    "METADATA_KEYS",
    "submission_format",
    "SubmissionError",
    "CheckReport",
    "check_predictions",
    "check_submission",
    "check_submission_file",
    "load_submission",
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
