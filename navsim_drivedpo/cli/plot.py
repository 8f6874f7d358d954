"""``drivedpo plot scene|training|scores`` (the ``viz`` extra: without matplotlib, one line and exit status 2)."""

from __future__ import annotations

from ..common.outputs import check_output
from .arg_types import non_negative_int, positive_int
from .exit_codes import OK, missing_dependency

FORCE_HELP = "overwrite an existing output (never an input)"


def _load_array(path):
    import numpy as np

    if path is None:
        return None
    if not path.endswith(".npy"):
        raise ValueError(f"{path}: expected a .npy array")
    return np.load(path, allow_pickle=False)


def _cmd_scene(a) -> int:
    from ..scenes.io import load_scene
    from ..viz.scene import agent_outputs, plot_scene

    check_output(a.out, (a.scene, a.agent, a.checkpoint, a.probabilities, a.vocabulary), force=a.force)
    record = load_scene(a.scene)
    probs, vocab, selected = _load_array(a.probabilities), _load_array(a.vocabulary), None
    if a.agent or a.checkpoint:
        from ..evaluation.common import load_agent

        if not a.agent:
            raise ValueError("--checkpoint needs --agent CONFIG (the agent YAML the checkpoint belongs to)")
        agent = load_agent(a.agent, a.checkpoint)
        agent.initialize()
        res = agent_outputs(agent, record)
        selected = res["selected"]
        if probs is None and res["probabilities"] is not None:
            probs, vocab = res["probabilities"], res["vocabulary"]
    if probs is not None and vocab is None:
        raise ValueError("--probabilities needs --vocabulary (or an --agent with a vocabulary)")
    plot_scene(
        record,
        a.out,
        probabilities=probs,
        vocabulary=vocab,
        top_k=a.top_k,
        chosen=a.chosen_index,
        rejected=a.rejected_index,
        selected=selected,
        show_lidar=not a.no_lidar,
    )
    print(f"wrote {a.out}")
    return OK


def _cmd_sensors(a) -> int:
    import glob
    import os

    from ..common.outputs import check_output_dir
    from ..viz.scene import plot_family_sensors

    earlier = [os.path.basename(p) for p in sorted(glob.glob(os.path.join(glob.escape(a.out), "sensors_*.png")))]
    check_output_dir(a.out, earlier, (a.scenes,), force=a.force)
    for fam, path in plot_family_sensors(a.scenes, a.out, index=a.index).items():
        print(f"wrote {path}")
    return 0


def _cmd_training(a) -> int:
    from ..viz.training import plot_training

    check_output(a.out, (a.log,), force=a.force)
    plot_training(a.log, a.out)
    print(f"wrote {a.out}")
    return OK


def _cmd_scores(a) -> int:
    from ..viz.scores import plot_scores

    check_output(a.out, tuple(a.csv), force=a.force)
    plot_scores(a.csv, a.out, labels=a.labels)
    print(f"wrote {a.out}")
    return OK


def _wrap(fn):
    def run(a) -> int:
        from ..viz import MatplotlibMissing

        try:
            return fn(a)
        except MatplotlibMissing as e:
            return missing_dependency("drivedpo plot", e)

    return run


def register(sub) -> None:
    """Add ``plot`` (scene / training / scores) to an argparse sub-parser collection."""
    p = sub.add_parser("plot", help="pictures: scene BEV, training curves, PDMS breakdown (needs matplotlib)")
    ps = p.add_subparsers(dest="plot_command", required=True, metavar="SUBCOMMAND")

    s = ps.add_parser("scene", help="BEV of one scene: map, agents, human / agent trajectories, anchors by pi, LiDAR")
    s.add_argument("--scene", required=True, help="a *.scene.npz file")
    s.add_argument("--out", required=True, help="PNG to write")
    s.add_argument(
        "--agent",
        metavar="CONFIG",
        help="agent YAML or builtin (constant_velocity, human, pdm_closed): draws its trajectory and pi",
    )
    s.add_argument("--checkpoint", help="weights for the --agent YAML")
    s.add_argument(
        "--probabilities", metavar="NPY", help="(N,) policy probabilities pi to colour the anchors (with --vocabulary)"
    )
    s.add_argument("--vocabulary", metavar="NPY", help="(N, T, 3) anchor vocabulary")
    s.add_argument("--top-k", type=positive_int, default=20, help="anchors drawn (most probable first; default 20)")
    s.add_argument("--chosen-index", type=int, help="DPO chosen anchor (index into the vocabulary)")
    s.add_argument("--rejected-index", type=int, help="DPO rejected anchor (index into the vocabulary)")
    s.add_argument("--no-lidar", action="store_true", help="omit the LiDAR panel")
    s.add_argument("--force", action="store_true", help=FORCE_HELP)
    s.set_defaults(func=_wrap(_cmd_scene))

    f = ps.add_parser("sensors", help="one figure per family: camera frames of the 4 history frames and the LiDAR BEV")
    f.add_argument("--scenes", required=True, help="a suite directory (with manifest.json)")
    f.add_argument("--out", required=True, help="directory for sensors_<family>.png")
    f.add_argument(
        "--index", type=non_negative_int, default=0, help="which scene of each family (manifest order; default 0)"
    )
    f.add_argument("--force", action="store_true", help="replace sensors_*.png of an earlier run in --out")
    f.set_defaults(func=_wrap(_cmd_sensors))

    t = ps.add_parser("training", help="loss parts and DPO margins over steps from a JSONL metrics log")
    t.add_argument("--log", required=True, help="JSONL: one dict per line with 'step' and numeric keys")
    t.add_argument("--out", required=True)
    t.add_argument("--force", action="store_true", help=FORCE_HELP)
    t.set_defaults(func=_wrap(_cmd_training))

    c = ps.add_parser("scores", help="PDMS breakdown per metric and per family from evaluation CSVs")
    c.add_argument("--csv", required=True, nargs="+", help="pdm_scores.csv files (ours or NAVSIM's)")
    c.add_argument("--labels", nargs="+", help="one label per CSV (default: parent folder names)")
    c.add_argument("--out", required=True)
    c.add_argument("--force", action="store_true", help=FORCE_HELP)
    c.set_defaults(func=_wrap(_cmd_scores))
