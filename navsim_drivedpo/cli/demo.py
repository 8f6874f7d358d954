"""``drivedpo demo``: the end-to-end pipeline on the embedded default (``make demo``).

Output rule (docs/cli.md, "Outputs and --force"): ``--out`` is the demo's own folder. A rerun with the same
parameters continues it (finished steps are reused, ``make demo`` twice is fine); a folder of a demo with other
parameters (``demo_params.json``) or one holding files a demo does not write is refused unless ``--force``,
which removes the demo's own outputs only (:data:`DEMO_OUTPUTS`, ``anchors_*``) and starts afresh.
"""

from __future__ import annotations

import fnmatch
import json
import os
import shutil

from .arg_types import int_at_least, positive_int
from .exit_codes import OK

#: what ``run_demo`` writes into ``--out`` (besides ``anchors_<N>.npy`` / ``.json``); the parameters file first
DEMO_PARAMS = "demo_params.json"
DEMO_OUTPUTS = (
    DEMO_PARAMS,
    "agent_light.yaml",
    "scenes",
    "pdms_cache",
    "train_config.json",
    "train",
    "eval",
    "figures",
    "results.md",
)
_DEMO_PATTERNS = ("anchors_*.npy", "anchors_*.json")
#: the parameters that change the demo's results (--workers does not)
PARAMS = ("n", "seed", "anchors", "distill_epochs", "dpo_epochs")


def _ours(name: str) -> bool:
    return name in DEMO_OUTPUTS or any(fnmatch.fnmatch(name, p) for p in _DEMO_PATTERNS) or name.startswith(".tmp-")


def prepare_demo_dir(out: str, params: dict, force: bool) -> None:
    """Apply the output rule above to ``out`` and record ``params`` in it (:class:`OutputRefusedError` on refusal)."""
    from ..common.atomic import atomic_write_json
    from ..common.errors import OutputRefusedError

    if os.path.lexists(out) and not os.path.isdir(out):
        raise OutputRefusedError(out, "--out exists and is not a directory")
    entries = sorted(os.listdir(out)) if os.path.isdir(out) else []
    reasons = []
    marker = os.path.join(out, DEMO_PARAMS)
    if os.path.exists(marker):
        try:
            with open(marker) as fh:
                old = json.load(fh)
        except (OSError, ValueError):
            old = {}
        changed = [k for k in PARAMS if not isinstance(old, dict) or old.get(k) != params[k]]
        if changed:
            was = ", ".join(f"{k} {old.get(k) if isinstance(old, dict) else None!r} -> {params[k]!r}" for k in changed)
            reasons.append(f"holds a demo run with other parameters ({was})")
    foreign = [e for e in entries if not _ours(e)]
    if foreign:
        reasons.append(f"holds files a demo does not write ({', '.join(foreign[:3])})")
    if reasons and not force:
        raise OutputRefusedError(out, "; ".join(reasons) + "; pass --force to remove the demo's own outputs there")
    if reasons:  # --force: our own outputs only
        for e in entries:
            if _ours(e):
                p = os.path.join(out, e)
                shutil.rmtree(p) if os.path.isdir(p) and not os.path.islink(p) else os.unlink(p)
    atomic_write_json(marker, dict(params), indent=1)


def _cmd_demo(a) -> int:
    from ..experiments.demo import run_demo

    params = {k: getattr(a, k) for k in PARAMS}
    prepare_demo_dir(a.out, params, a.force)
    run_demo(a.out, workers=a.workers, **params)
    return OK


def register(sub) -> None:
    d = sub.add_parser("demo", help="the end-to-end pipeline on the embedded default")
    d.add_argument("--out", default="demo_output")
    d.add_argument("--n", type=positive_int, default=400, help="synthetic scenes")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--anchors", type=int_at_least(2), default=256, help="vocabulary size")
    d.add_argument("--distill-epochs", type=positive_int, default=30)
    d.add_argument("--dpo-epochs", type=positive_int, default=10)
    d.add_argument("--workers", type=positive_int, default=2)
    d.add_argument(
        "--force",
        action="store_true",
        help="--out holds another demo run or other files: remove the demo's own outputs there and start afresh",
    )
    d.set_defaults(func=_cmd_demo)
