"""``drivedpo evaluate``: PDM-score agents on scene files (NAVSIM ``run_pdm_score``'s CSV; docs/evaluation.md)."""

from __future__ import annotations

import sys

from .exit_codes import FAILURE, NOTHING_RAN, OK

#: ``evaluation.common.BUILTIN_AGENTS``, restated so that building the parser imports nothing heavy
#: (tests/cli checks it)
BUILTIN_AGENTS = ("constant_velocity", "human", "pdm_closed")
AGENT_HELP = f"an agent YAML (agent_configs/*.yaml) or a builtin: {', '.join(BUILTIN_AGENTS)}"


def _check_outputs(a) -> None:
    """--out never inside --scenes or naming an input; an earlier run's files (per agent folder) only with --force."""
    import os

    from ..common.outputs import check_output_dir
    from ..evaluation.evaluate import CSV_NAME, FAILURES_NAME, SUMMARY_NAME

    inputs = [a.scenes, a.checkpoint, a.two_stage] + [s for s in a.agent if s not in BUILTIN_AGENTS]
    outs = (
        [a.out]
        if len(a.agent) == 1
        else [
            os.path.join(a.out, s if s in BUILTIN_AGENTS else os.path.splitext(os.path.basename(s))[0]) for s in a.agent
        ]
    )
    for out in outs:
        check_output_dir(out, (CSV_NAME, FAILURES_NAME, SUMMARY_NAME), inputs, force=a.force)


def _cmd_evaluate(a) -> int:
    from ..evaluation.runs import evaluate_agents

    if a.two_stage:
        if a.metric_set == "v1.1":
            raise ValueError("--two-stage: the two-stage (navhard) evaluation is NAVSIM v2's; use --metric-set v2")
        a.metric_set = "v2"
    elif a.traffic is not None:
        raise ValueError("--traffic: only with --two-stage (the one-stage evaluation replays the log, as NAVSIM's)")
    a.metric_set = a.metric_set or "v1.1"
    _check_outputs(a)
    if a.two_stage and a.strict:  # pairs the split leaves out: an error before anything runs
        from ..evaluation.two_stage_mapping import resolve_frames

        resolve_frames(a.scenes, a.two_stage, a.split, strict=True)

    def skip(spec, e) -> None:
        print(f"drivedpo evaluate: skipping {spec}: {e}", file=sys.stderr)

    run = evaluate_agents(
        a.agent,
        a.scenes,
        a.out,
        checkpoint=a.checkpoint,
        split=a.split,
        progress=not a.quiet,
        on_skip=skip,
        metric_set=a.metric_set,
        two_stage=a.two_stage,
        traffic=a.traffic,
    )
    if not run.evaluated:
        return NOTHING_RAN
    if a.fail_on_invalid and run.with_failures:
        return FAILURE
    return OK


def register(sub) -> None:
    e = sub.add_parser("evaluate", help="PDM-score an agent on scene files (NAVSIM run_pdm_score's CSV)")
    e.add_argument(
        "--agent",
        required=True,
        nargs="+",
        metavar="CONFIG",
        help=AGENT_HELP + "; several = one sub-folder of --out each",
    )
    e.add_argument("--checkpoint", help="weights for a YAML agent (sets its checkpoint_path)")
    e.add_argument("--scenes", required=True, help="scene directory (manifest.json + *.scene.npz)")
    e.add_argument("--out", required=True, help="output directory: pdm_scores.csv, failures.json, summary.txt")
    e.add_argument("--split", help="only this split of the manifest (train / val / test)")
    e.add_argument(
        "--strict",
        action="store_true",
        help="with --two-stage and --split: mapping pairs without a frame in the split are an error (default: "
        "named on stderr and in the summary, and left out)",
    )
    e.add_argument(
        "--metric-set",
        choices=("v1.1", "v2"),
        default=None,
        help="NAVSIM v1.1 PDMS (default) or NAVSIM v2 EPDMS, one stage (NAVSIM v2's one-stage CSV columns); "
        "v2 with --two-stage",
    )
    e.add_argument(
        "--two-stage",
        metavar="MAPPING",
        help="NAVSIM v2's two-stage (navhard) evaluation: a YAML / JSON file with reactive_all_mapping "
        "(NAVSIM's split config works; docs/evaluation.md); the CSV gets NAVSIM run_pdm_score.py's stage columns",
    )
    e.add_argument(
        "--traffic",
        choices=("reactive", "non_reactive"),
        default=None,
        help="with --two-stage: traffic agents of both stages, reactive IDM (default, as NAVSIM) or log replay",
    )
    e.add_argument("--fail-on-invalid", action="store_true", help="exit status 1 when any token failed")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.add_argument("--force", action="store_true", help="replace the results of an earlier run in --out")
    e.set_defaults(func=_cmd_evaluate)
