"""``drivedpo bench score|epdms|cache|api|agent``: benchmarks (``make bench``); every input is an argument.

``drivedpo bench ...`` runs on one core: :func:`navsim_drivedpo.cli.main.main` sets the BLAS thread variables
before numpy loads.
"""

from __future__ import annotations

from .exit_codes import OK

_VOCAB_HELP = (
    "vocabulary .npy (default: the package's default vocabulary; make bench passes the public 8192 one when present)"
)


def _cmd_score(a) -> int:
    from ..bench.scoring import run_scoring_bench

    return run_scoring_bench(
        vocabulary=a.vocabulary,
        scenes_json=a.scenes_json,
        repeat=a.repeat,
        navsim=a.navsim,
        nuplan=a.nuplan,
        navsim_python=a.navsim_python,
        navsim_timing=a.navsim_timing,
        navsim_sample=a.navsim_sample,
    )


def _cmd_epdms(a) -> int:
    from ..bench.epdms import bench_epdms

    bench_epdms(a.vocabulary, scenes_json=a.scenes_json, repeat=a.repeat, synthetic=a.synthetic)
    return OK


def _cmd_cache(a) -> int:
    from ..bench.caches import bench_cache

    bench_cache(a.vocabulary, scenes=a.scenes)
    return OK


def _cmd_api(a) -> int:
    import glob
    import os

    import numpy as np

    from ..anchors.vocabulary import resolve_vocabulary_path
    from ..bench.scorer_api import run_scorer_api_bench

    files = sorted(glob.glob(os.path.join(a.scenes_json, "*.json"))) if a.scenes_json else []
    if not files:
        raise FileNotFoundError(f"--scenes-json: no *.json scene in {a.scenes_json!r}")
    anchors = np.load(resolve_vocabulary_path(a.vocabulary), allow_pickle=False).astype(np.float64)
    run_scorer_api_bench(
        files[: a.scenes],
        anchors,
        interval=0.1 if anchors.shape[1] == 40 else 0.5,
        repeat=a.repeat,
        cold=not a.no_cold,
        navsim=a.navsim,
        nuplan=a.nuplan,
        navsim_python=a.navsim_python,
        navsim_timing=a.navsim_timing,
        navsim_sample=a.navsim_sample,
        navsim_v2=a.navsim_v2,
    )
    return OK


def _cmd_agent(a) -> int:
    from ..bench.agent import bench_agent

    bench_agent(batch=a.batch, threads=a.threads, vocabulary_path=a.vocabulary)
    return OK


def register(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks (make bench): scoring, cache build, agent")
    b = b.add_subparsers(dest="bench_command", required=True, metavar="SUBCOMMAND")
    s = b.add_parser("score", help="PDM scoring of every anchor per scene (one core)")
    s.add_argument("--vocabulary", "--anchors", dest="vocabulary", default=None, metavar="FILE", help=_VOCAB_HELP)
    s.add_argument(
        "--scenes-json",
        default=None,
        metavar="DIR",
        help="folder of pdm-scene/1 JSON scenes to time as well (make bench: tests/fixtures/scenes_json)",
    )
    s.add_argument("--repeat", type=int, default=1)
    s.add_argument(
        "--navsim", default=None, help="NAVSIM v1.1 checkout (folder containing navsim/) for side-by-side ratios"
    )
    s.add_argument("--nuplan", default=None, help="nuplan-devkit checkout (folder containing nuplan/)")
    s.add_argument("--navsim-python", default=None, help="python of an environment where NAVSIM's deps are installed")
    s.add_argument(
        "--navsim-timing",
        default=None,
        metavar="FILE",
        help="NAVSIM timing script (dev/navsim_parity/navsim_timing.py of a checkout); needed with --navsim",
    )
    s.add_argument("--navsim-sample", type=int, default=100, help="candidates timed one by one in NAVSIM")
    s.set_defaults(func=_cmd_score)
    e = b.add_parser("epdms", help="NAVSIM v2 EPDMS vs v1.1 PDMS scoring of every anchor, side by side (one core)")
    e.add_argument("--vocabulary", "--anchors", dest="vocabulary", default=None, metavar="FILE", help=_VOCAB_HELP)
    e.add_argument(
        "--scenes-json",
        default=None,
        metavar="DIR",
        help="pdm-scene/1 JSON scenes with navsim_v2 blocks (make bench: tests/fixtures/navsim_v2/scenes); "
        "default: synthetic scenes",
    )
    e.add_argument("--repeat", type=int, default=3)
    e.add_argument("--synthetic", type=int, default=6, help="synthetic scenes when no --scenes-json (default 6)")
    e.set_defaults(func=_cmd_epdms)
    c = b.add_parser("cache", help="PDMS cache build throughput with 1 and 2 workers (real scorer)")
    c.add_argument("--vocabulary", "--anchors", dest="vocabulary", default=None, metavar="FILE", help=_VOCAB_HELP)
    c.add_argument("--scenes", type=int, default=12, help="synthetic scenes (default 12)")
    c.set_defaults(func=_cmd_cache)
    p = b.add_parser(
        "api", help="library scorer latency: context, 64 / 1,024 / 8,192 candidates, cold start (one core)"
    )
    p.add_argument("--vocabulary", "--anchors", dest="vocabulary", default=None, metavar="FILE", help=_VOCAB_HELP)
    p.add_argument("--scenes-json", required=True, metavar="DIR", help="folder of pdm-scene/1 JSON scenes")
    p.add_argument("--scenes", type=int, default=3, help="scenes timed (the first N files, sorted; default 3)")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--no-cold", action="store_true", help="skip the fresh-process cold-start measurement")
    p.add_argument("--navsim", default=None, help="NAVSIM v1.1 checkout (folder containing navsim/) for the ratio")
    p.add_argument(
        "--navsim-v2",
        default=None,
        metavar="DIR",
        help="NAVSIM v2.2 checkout (folder containing navsim/) for the v2 ratio (same --nuplan, --navsim-python)",
    )
    p.add_argument("--nuplan", default=None, help="nuplan-devkit checkout (folder containing nuplan/)")
    p.add_argument("--navsim-python", default=None, help="python of an environment where NAVSIM's deps are installed")
    p.add_argument("--navsim-timing", default=None, metavar="FILE", help="dev/navsim_parity/navsim_timing.py")
    p.add_argument("--navsim-sample", type=int, default=20, help="candidates timed one by one in NAVSIM")
    p.set_defaults(func=_cmd_api)
    g = b.add_parser("agent", help="light-config training step, compute_trajectory, parameter counts")
    g.add_argument(
        "--vocabulary", default=None, metavar="FILE", help="vocabulary .npy (default: the package's default)"
    )
    g.add_argument("--batch", type=int, default=16)
    g.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1: steadier on a shared machine)")
    g.set_defaults(func=_cmd_agent)
