"""``drivedpo submit``: NAVSIM v1.1 / v2 leaderboard submission pickle: create, ``--check``, ``--convert``."""

from __future__ import annotations

from .evaluate import AGENT_HELP
from .exit_codes import FAILURE, OK

_REQUIRED = ("agent", "scenes", "out", "team_name", "authors", "email", "institution", "country")


def _cmd_submit(a) -> int:
    from ..evaluation.submission import check_submission_file, convert_submission, create_submission, expected_tokens

    if a.check:
        expected = expected_tokens(a.scenes, a.split, a.split_tokens) if (a.split_tokens or a.scenes) else None
        expected_two = None
        if a.stage_two_tokens or a.stage_two_scenes:
            expected_two = expected_tokens(a.stage_two_scenes, None, a.stage_two_tokens)
        if a.two_stage:
            if not a.scenes:
                raise ValueError("--check --two-stage MAPPING needs --scenes DIR (where the mapping's frames are)")
            from ..evaluation.submission import two_stage_tokens

            expected, expected_two, _ = two_stage_tokens(a.scenes, a.two_stage, a.split, strict=a.strict)
        report = check_submission_file(a.check, expected, expected_two)
        print(report.format())
        return OK if report.ok else FAILURE
    from ..common.outputs import check_output

    if a.convert:
        if not a.out:
            raise ValueError("--convert needs --out FILE")
        check_output(a.out, (a.convert, a.split_tokens, a.checkpoint, a.agent), force=a.force)
        report = convert_submission(a.convert, a.out)
        print(report.format())
        print(f"wrote {a.out}")
        return OK
    missing = [f"--{k.replace('_', '-')}" for k in _REQUIRED if not getattr(a, k)]
    if missing:
        raise ValueError(f"submit: missing {' '.join(missing)} (or use --check FILE / --convert FILE)")
    check_output(a.out, (a.split_tokens, a.checkpoint, a.agent, a.two_stage), force=a.force)
    if a.two_stage and a.strict:  # pairs the split leaves out: an error before anything runs
        from ..evaluation.submission import two_stage_tokens

        two_stage_tokens(a.scenes, a.two_stage, a.split, strict=True)
    from ..evaluation.common import load_agent

    agent = load_agent(a.agent, a.checkpoint)
    report = create_submission(
        agent,
        a.scenes,
        a.out,
        team_name=a.team_name,
        authors=a.authors,
        email=a.email,
        institution=a.institution,
        country=a.country,
        split=a.split,
        split_tokens=a.split_tokens,
        progress=not a.quiet,
        navsim_format=a.format,
        stage_two_scenes=a.stage_two_scenes,
        two_stage=a.two_stage,
    )
    print(report.format())
    print(f"wrote {a.out} ({report.num_tokens} tokens)")
    return OK


def register(sub) -> None:
    s = sub.add_parser("submit", help="NAVSIM v1.1 / v2 leaderboard submission pickle: create, --check, --convert")
    s.add_argument("--agent", metavar="CONFIG", help=AGENT_HELP + " (not privileged ones)")
    s.add_argument("--checkpoint")
    s.add_argument("--scenes", help="scene directory: the split's tokens and inputs")
    s.add_argument("--out", help="submission file to write")
    s.add_argument("--force", action="store_true", help="overwrite an existing output file (never an input)")
    s.add_argument("--team-name")
    s.add_argument("--authors")
    s.add_argument("--email")
    s.add_argument("--institution")
    s.add_argument("--country", help="stored under NAVSIM's key 'country / region'")
    s.add_argument("--split", help="split of the manifest to predict (e.g. test)")
    s.add_argument(
        "--strict",
        action="store_true",
        help="with --two-stage and --split: mapping pairs without a frame in the split are an error (default: "
        "named on stderr, and left out)",
    )
    s.add_argument(
        "--split-tokens", metavar="FILE", help="the split's full token list, one per line (overrides the scene set)"
    )
    s.add_argument(
        "--format",
        choices=("v1.1", "v2"),
        default="v1.1",
        help="NAVSIM v1.1 ('predictions') or v2 (first_stage_predictions + second_stage_predictions); --check "
        "reads either",
    )
    s.add_argument(
        "--stage-two-scenes",
        metavar="DIR",
        help="v2: scene files of the second-stage frames (two-stage splits); omitted = no second stage",
    )
    s.add_argument(
        "--two-stage",
        metavar="MAPPING",
        help="v2: a two-stage split's mapping file (reactive_all_mapping; NAVSIM's split YAML works): first stage = "
        "the now / previous frames of the pairs in --split, second stage = their second-stage frames, from --scenes",
    )
    s.add_argument(
        "--stage-two-tokens", metavar="FILE", help="v2 --check: the second stage's full token list, one per line"
    )
    s.add_argument("--check", metavar="FILE", help="validate an existing submission (restricted unpickler)")
    s.add_argument(
        "--convert", metavar="FILE", help="re-pickle with NAVSIM's classes (run inside a NAVSIM env) into --out"
    )
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_submit)
