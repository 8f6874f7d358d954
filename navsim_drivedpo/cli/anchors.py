"""``drivedpo anchors ...`` subcommands; :func:`register` adds them to the ``drivedpo`` parser.

``drivedpo anchors build (--scenes DIR | --navsim-logs DIR) --n 8192 --out anchors/NAME.npy [--seed 0]``
    k-means vocabulary from human trajectories (10 Hz, 4 s; see :mod:`.trajectories`), written
    atomically with a sidecar ``NAME.json`` (command, seed, data, n, sha256).
``drivedpo anchors info PATH``
    shape, sampling, value ranges and sha256 of a vocabulary file.
"""

from __future__ import annotations

import os
import shlex
import sys
import time
from typing import Any, Dict

from .exit_codes import OK, USAGE


def _command_line(a) -> str:
    parts = ["drivedpo", "anchors", "build"]
    if a.scenes:
        parts += ["--scenes", a.scenes]
    else:
        parts += ["--navsim-logs", a.navsim_logs]
    parts += ["--n", str(a.n), "--out", a.out, "--seed", str(a.seed)]
    if a.iters != 50:
        parts += ["--iters", str(a.iters)]
    if a.tol != 1e-4:
        parts += ["--tol", repr(a.tol)]
    if a.heading_weight != 1.0:
        parts += ["--heading-weight", repr(a.heading_weight)]
    if a.poses != 40:
        parts += ["--poses", str(a.poses)]
    if a.max_scenes is not None:
        parts += ["--max-scenes", str(a.max_scenes)]
    return " ".join(shlex.quote(p) for p in parts)


def _suite_info(directory: str) -> Dict[str, Any]:
    import json

    p = os.path.join(directory, "manifest.json")
    if not os.path.isfile(p):
        return {}
    try:
        with open(p) as fh:
            m = json.load(fh)
        return {
            "suite": {"format": m.get("format"), "seed": m.get("seed"), "n": m.get("n"), "families": m.get("families")}
        }
    except (OSError, ValueError):
        return {}


def _cmd_build(a) -> int:
    from ..anchors.build import build_vocabulary, sidecar_path, write_vocabulary
    from ..anchors.trajectories import trajectories_from_navsim_logs, trajectories_from_scenes
    from ..common.outputs import check_output

    check_output(a.out, (a.scenes, a.navsim_logs), force=a.force)
    check_output(sidecar_path(a.out), (a.scenes, a.navsim_logs), force=a.force, flag="--out's sidecar .json")
    t0 = time.perf_counter()
    if a.scenes:
        data = trajectories_from_scenes(a.scenes, max_scenes=a.max_scenes, progress=not a.quiet)
        data_info: Dict[str, Any] = {"kind": "scenes", "path": a.scenes, **_suite_info(a.scenes)}
    else:
        try:
            data = trajectories_from_navsim_logs(a.navsim_logs, max_scenes=a.max_scenes, progress=not a.quiet)
        except RuntimeError as e:  # NAVSIM not importable: a missing dependency
            print(f"drivedpo: error: {e}", file=sys.stderr)
            return USAGE
        data_info = {"kind": "navsim-logs", "path": a.navsim_logs}
    data_info.update(
        {
            "num_trajectories": int(len(data.trajectories)),
            "trajectory_sources": data.sources,
            "trajectories": "human, 10 Hz over 4 s, ego rear-axle frame (see navsim_drivedpo/anchors/trajectories.py)",
        }
    )
    t1 = time.perf_counter()
    if not a.quiet:
        print(
            f"anchors: {len(data.trajectories)} trajectories ({data.sources}) in {t1 - t0:.1f} s; k-means n={a.n} ..."
        )
    build = build_vocabulary(
        data.trajectories,
        a.n,
        seed=a.seed,
        max_iter=a.iters,
        tol=a.tol,
        heading_weight=a.heading_weight,
        num_poses=a.poses,
        verbose=a.verbose,
    )
    t2 = time.perf_counter()
    provenance = {
        "command": _command_line(a),
        "seed": int(a.seed),
        "data": data_info,
        "kmeans_settings": {"max_iter": int(a.iters), "tol": float(a.tol), "heading_weight": float(a.heading_weight)},
    }
    meta = write_vocabulary(a.out, build, provenance)
    r = build.result
    print(
        f"anchors: wrote {a.out} {tuple(meta['shape'])} and {sidecar_path(a.out)}; k-means {r.n_iter} iterations "
        f"({'converged' if r.converged else 'iteration cap'}), inertia {r.inertia:.4g}, {t2 - t1:.1f} s; sha256 "
        f"{meta['sha256'][:16]}"
    )
    return OK


def _cmd_info(a) -> int:
    from ..anchors.vocabulary import file_sha256, interval_of, load_vocabulary, vocabulary_hash

    v = load_vocabulary(a.path)
    dt = interval_of(v)
    end = v[:, -1]
    print(f"{a.path}: {v.shape[0]} anchors x {v.shape[1]} poses at {dt} s (4 s)")
    print(f"  final x [m]   min {end[:, 0].min():8.2f}  max {end[:, 0].max():8.2f}")
    print(f"  final y [m]   min {end[:, 1].min():8.2f}  max {end[:, 1].max():8.2f}")
    print(f"  heading [rad] min {v[..., 2].min():8.3f}  max {v[..., 2].max():8.3f}")
    print(f"  sha256 (file)  {file_sha256(a.path)}")
    print(f"  sha256 (array) {vocabulary_hash(v)}")
    return OK


def register(sub) -> None:
    """Add ``anchors build`` and ``anchors info`` to an argparse subparsers object."""
    p = sub.add_parser("anchors", help="build and inspect trajectory-anchor vocabularies")
    asub = p.add_subparsers(dest="anchors_command", required=True, metavar="SUBCOMMAND")
    b = asub.add_parser("build", help="k-means anchor vocabulary from human trajectories")
    src = b.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenes", help="directory of drivedpo *.scene.npz files (e.g. a synthetic suite)")
    src.add_argument(
        "--navsim-logs", dest="navsim_logs", help="NAVSIM v1.1 navsim_logs/<split> directory (needs NAVSIM importable)"
    )
    b.add_argument("--n", type=int, default=8192, help="number of anchors (default 8192)")
    b.add_argument("--out", required=True, help="output .npy (a sidecar .json is written next to it)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--force", action="store_true", help="overwrite an existing --out and its sidecar (never an input)")
    b.add_argument("--iters", type=int, default=50, help="maximum Lloyd iterations (default 50)")
    b.add_argument("--tol", type=float, default=1e-4, help="early-stop tolerance (relative to the data variance)")
    b.add_argument(
        "--heading-weight",
        dest="heading_weight",
        type=float,
        default=1.0,
        help="metres per radian of heading in the k-means distance",
    )
    b.add_argument("--poses", type=int, choices=(40, 8), default=40, help="40 poses at 0.1 s (default) or 8 at 0.5 s")
    b.add_argument("--max-scenes", dest="max_scenes", type=int, default=None)
    b.add_argument("--quiet", action="store_true")
    b.add_argument("--verbose", action="store_true", help="one line per k-means iteration")
    b.set_defaults(func=_cmd_build)
    i = asub.add_parser("info", help="summary of a vocabulary file")
    i.add_argument("path")
    i.set_defaults(func=_cmd_info)
