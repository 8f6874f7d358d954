"""``drivedpo cache build|verify|stats|export-gtrs|import-gtrs``; :func:`register` adds them to the drivedpo parser.

Exit statuses (:mod:`.exit_codes`): 0 success; 1 failed scenes (build/import) or problems found (verify); 2 unusable
input or refused (wrong format, vocabulary / scorer mismatch, missing dependency): the library raises a ValueError
(:class:`~navsim_drivedpo.caches.format.CacheError`) that ``drivedpo``'s ``main`` reports as ``drivedpo: error: ...``.
``python -m navsim_drivedpo.cli cache ...`` runs them without the console script.
"""

from __future__ import annotations

import json
import sys

from ..scoring.metric_sets import TAU as PDMS_TAU  # imports no numpy
from .arg_types import finite_float, positive_int
from .exit_codes import FAILURE, OK

MAX_LISTED = 20
#: parser default, restated here so that building the parser imports no numpy; tests/cli checks it against
#: ``caches.format.DEFAULT_SHARD_SIZE``
DEFAULT_SHARD_SIZE = 128


def _print_failures(failed, out=None) -> None:
    """List the failed scenes on ``out`` (default: ``sys.stderr`` as it is at the call, not at import: a stream
    bound at import outlives a redirected or captured stderr, and writing to it after it closed fails)."""
    if not failed:
        return
    out = sys.stderr if out is None else out
    print(
        f"{len(failed)} scene(s) failed (all recorded in index.json; rerun the same command to retry them):", file=out
    )
    for i, (t, why) in enumerate(failed.items()):
        if i == MAX_LISTED:
            print(f"  … and {len(failed) - MAX_LISTED} more", file=out)
            break
        print(f"  {t}: {why}", file=out)


def _summary(r, verb: str) -> str:
    rate = r.anchor_scenes_per_s
    stale = getattr(r, "shards_stale", 0)
    changed = f", {stale} rescored: their scenes changed since they were scored" if stale else ""
    damaged = getattr(r, "shards_damaged", 0)
    if damaged:
        changed += f", {damaged} rebuilt: missing, truncated or failing their sha256"
    s = (
        f"{verb} {r.out_dir}: {r.num_scenes} scenes x {r.num_anchors} anchors in {r.num_shards} shards "
        f"({r.shards_built} written, {r.shards_skipped} already complete{', resumed' if r.resumed else ''}{changed}), "
        f"scorer {r.scorer_version}, {r.seconds:.1f} s"
    )
    if r.scenes_scored:
        s += f", {rate:,.0f} anchor-scenes/s"
    return s


def _cmd_build(a) -> int:
    from ..caches.builder import build_cache

    r = build_cache(
        a.out,
        a.anchors,
        scenes_dir=a.scenes,
        navsim_metric_cache=a.navsim_metric_cache,
        workers=a.workers,
        ray=a.ray is not None,
        ray_address=a.ray or None,
        shard_size=a.shard_size,
        score_fn=a.scorer,
        start_method=a.start_method,
        progress=not a.quiet,
        metric_set=a.metric_set,
    )
    print(_summary(r, "cache build"))
    _print_failures(r.failed)
    return FAILURE if r.failed else OK


def _cmd_verify(a) -> int:
    from ..caches.verify import verify_cache

    problems = verify_cache(a.dir, scenes_dir=a.scenes, anchors=a.anchors, checksums=not a.no_checksums)
    if problems:
        print(f"cache verify {a.dir}: {len(problems)} problem(s)")
        for p in problems:
            print(f"  - {p}")
        return FAILURE
    print(f"cache verify {a.dir}: OK")
    return OK


def _cmd_stats(a) -> int:
    from ..caches.verify import cache_stats, format_stats

    s = cache_stats(a.dir, tau=a.tau)
    print(json.dumps(s, indent=1, sort_keys=True) if a.json else format_stats(s))
    return OK


def _cmd_export(a) -> int:
    from ..caches.gtrs import export_gtrs
    from ..common.outputs import check_output

    check_output(a.out, (a.dir,), force=a.force)
    import os

    from ..common.errors import OutputRefusedError

    if os.path.realpath(a.out).startswith(os.path.realpath(a.dir) + os.sep):
        raise OutputRefusedError(
            a.out,
            f"inside the cache folder {a.dir} (verify and the loader check its files): write the pickle elsewhere",
        )
    n = export_gtrs(a.dir, a.out, dtype=a.dtype)
    print(f"cache export-gtrs: {n} tokens -> {a.out}")
    return OK


def _cmd_import(a) -> int:
    from ..caches.gtrs import import_gtrs

    r = import_gtrs(
        a.file, a.anchors, a.out, shard_size=a.shard_size, scorer_version=a.scorer_version, metric_set=a.metric_set
    )
    print(_summary(r, "cache import-gtrs"))
    _print_failures(r.failed)
    return FAILURE if r.failed else OK


def register(sub) -> None:
    """Add ``cache build|verify|stats|export-gtrs|import-gtrs`` to an argparse subparsers object."""
    cp = sub.add_parser("cache", help="per-anchor PDMS caches: build, verify, stats, GTRS import/export")
    cs = cp.add_subparsers(dest="cache_command", required=True, metavar="SUBCOMMAND")
    _add_build(cs)
    _add_verify(cs)
    _add_stats(cs)
    _add_export(cs)
    _add_import(cs)


def _add_build(cs) -> None:
    b = cs.add_parser(
        "build",
        help="score every anchor on every scene and store the sub-scores (resumable)",
        description="Score every anchor of --anchors on every scene and store NC, DAC, DDC, EP, TTC, C "
        "per token (3 bytes per anchor per scene). Rerunning the same command resumes.",
    )
    b.add_argument(
        "--anchors",
        required=True,
        metavar="FILE",
        help="anchor vocabulary .npy, (N, 40, 3) at 0.1 s or (N, 8, 3) at 0.5 s",
    )
    b.add_argument("--out", required=True, metavar="DIR", help="cache directory (created, or resumed if it exists)")
    src = b.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenes", metavar="DIR", help="directory of *.scene.npz files (recursively)")
    src.add_argument("--navsim-metric-cache", metavar="DIR", help="a NAVSIM v1.1 metric cache (needs NAVSIM + nuPlan)")
    b.add_argument(
        "--workers", type=positive_int, default=1, metavar="N", help="local worker processes (default 1: in-process)"
    )
    b.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: ADDRESS of a cluster (e.g. auto, ray://host:10001); without ADDRESS ray.init() defaults",
    )
    b.add_argument(
        "--shard-size",
        type=positive_int,
        default=DEFAULT_SHARD_SIZE,
        metavar="S",
        help=f"scenes per shard (default {DEFAULT_SHARD_SIZE})",
    )
    b.add_argument(
        "--scorer",
        default=None,
        metavar="MODULE:FUNCTION",
        help="score function (default navsim_drivedpo.scoring:score_candidates); its module defines SCORER_VERSION",
    )
    b.add_argument(
        "--metric-set",
        choices=("v1.1", "v2"),
        default="v1.1",
        help="NAVSIM v1.1 PDMS sub-scores (default) or NAVSIM v2 one-stage EPDMS sub-scores (scorer "
        "navsim_drivedpo.scoring.v2:score_candidates_v2); docs/metric_sets.md",
    )
    b.add_argument("--start-method", choices=("forkserver", "spawn"), default=None, help="multiprocessing start method")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_cmd_build)


def _add_verify(cs) -> None:
    v = cs.add_parser("verify", help="check shard sizes and checksums, completeness and header consistency")
    v.add_argument("dir")
    v.add_argument("--scenes", metavar="DIR", help="also check completeness against this scene directory")
    v.add_argument("--anchors", metavar="FILE", help="also check the vocabulary hash against this file")
    v.add_argument(
        "--no-checksums", action="store_true", help="skip sha256 of the shards (sizes and flags are still checked)"
    )
    v.set_defaults(func=_cmd_verify)


def _add_stats(cs) -> None:
    s = cs.add_parser("stats", help="per-metric distributions, share of PDMS < tau, size on disk, bytes per anchor")
    s.add_argument("dir")
    s.add_argument(
        "--tau", type=finite_float(0.0, 1.0), default=PDMS_TAU, help=f"PDMS threshold in [0, 1] (default {PDMS_TAU})"
    )
    s.add_argument("--json", action="store_true", help="print JSON instead of the table")
    s.set_defaults(func=_cmd_stats)


def _add_export(cs) -> None:
    e = cs.add_parser("export-gtrs", help="write a GTRS/Hydra-MDP score pickle {token: {metric: array(N)}}")
    e.add_argument("dir")
    e.add_argument("--out", required=True, metavar="FILE.pkl")
    e.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    e.add_argument("--force", action="store_true", help="overwrite an existing output file (never an input)")
    e.set_defaults(func=_cmd_export)


def _add_import(cs) -> None:
    i = cs.add_parser("import-gtrs", help="read a GTRS/Hydra-MDP score pickle (restricted unpickler) into a cache")
    i.add_argument("file", metavar="FILE.pkl")
    i.add_argument("--anchors", required=True, metavar="FILE", help="the vocabulary the pickle's arrays index")
    i.add_argument("--out", required=True, metavar="DIR")
    i.add_argument("--shard-size", type=positive_int, default=DEFAULT_SHARD_SIZE, metavar="S")
    i.add_argument(
        "--scorer-version", default="external:gtrs-pickle", help="recorded in the header (default %(default)s)"
    )
    i.add_argument(
        "--metric-set",
        choices=("v1.1", "v2"),
        default="v1.1",
        help="the pickle's metrics: NAVSIM v1.1 PDMS sub-scores (default) or NAVSIM v2 one-stage EPDMS sub-scores",
    )
    i.set_defaults(func=_cmd_import)
