"""The ``drivedpo`` command line: the parser is built from :data:`GROUPS`, one module per command.

Each group module has ``register(subparsers)`` and handlers that parse arguments and call library functions;
nothing heavy is imported until a handler runs, so ``drivedpo --help`` imports neither numpy nor torch.
Exit statuses: :mod:`.exit_codes`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import List, Optional

from ..common.threads import prefer_passive_waits
from . import exit_codes

#: the command modules (``navsim_drivedpo.cli.<name>``), in ``drivedpo --help`` order;
#: each registers ``drivedpo <name>``
GROUPS = (
    "scenes",
    "score",
    "anchors",
    "cache",
    "train",
    "ablate",
    "evaluate",
    "submit",
    "baseline",
    "plot",
    "demo",
    "bench",
)

_ONE_CORE = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drivedpo",
        description="DriveDPO for NAVSIM v1.1: scenes, PDM scoring, caches, training, evaluation.",
        epilog="exit status: 0 ok, 1 failures found, 2 usage or bad "
        "input, 3 nothing could run, 130 interrupted (docs/cli.md)",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in GROUPS:
        importlib.import_module(f"{__package__}.{name}").register(sub)
    return p


def main(argv: Optional[List[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    # idle OpenMP threads sleep instead of spinning (common/threads.py: spinning pools stall on a shared machine);
    # set before any command imports torch; a user's own OMP_WAIT_POLICY is kept
    prefer_passive_waits()
    if argv[:1] == ["bench"]:  # benchmarks run on one core: set before numpy / BLAS load
        for v in _ONE_CORE:
            os.environ[v] = "1"

    def go() -> object:
        args = build_parser().parse_args(argv)
        return args.func(args)

    return exit_codes.run(go)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
