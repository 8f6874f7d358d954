"""``drivedpo scenes generate|show|import-json|export-json|export-navsim``."""

from __future__ import annotations

import os
import time

from .arg_types import non_negative_int, positive_int
from .exit_codes import OK


def _cmd_generate(a) -> int:
    from ..scenes.summary import format_summary, summarize
    from ..synthetic.generator import generate_suite

    t = time.perf_counter()
    fams = [f for x in (a.families or []) for f in x.split(",") if f]
    generate_suite(
        a.out,
        a.n,
        a.seed,
        fams or None,
        progress=not a.quiet,
        force=a.force,
        lane_graph=a.lane_graph,
        two_stage=a.two_stage or 0,
    )
    dt = time.perf_counter() - t
    print(format_summary(summarize(a.out)))
    print(f"generated {a.n} scenes into {a.out} in {dt:.1f} s")
    if a.two_stage:
        from ..scenes.io import TWO_STAGE_DIR, TWO_STAGE_MAPPING_NAME

        print(
            f"two-stage: {a.n} previous frames and {a.n * a.two_stage} second-stage pairs in {a.out}/{TWO_STAGE_DIR}/, "
            f"mapping {a.out}/{TWO_STAGE_MAPPING_NAME} (drivedpo evaluate --metric-set v2 --two-stage MAPPING)"
        )
    return OK


def _cmd_show(a) -> int:
    from ..scenes.summary import format_summary, summarize

    print(format_summary(summarize(a.dir)))
    return OK


def _cmd_import_json(a) -> int:
    from ..scenes.io import SceneRecord, save_scene
    from ..scenes.scene_json import load_scene_json_with_lane_graph

    from ..common.outputs import check_output

    check_output(a.out, (a.file,), force=a.force)
    m, graph = load_scene_json_with_lane_graph(a.file)
    save_scene(a.out, SceneRecord(m, None, graph))
    lanes = f", lane graph of {len(graph)} lanes" if graph is not None else ""
    print(f"imported {a.file} -> {a.out} ({len(m.map)} map polygons, {len(m.objects)} tracked objects{lanes})")
    return OK


def _cmd_export_json(a) -> int:
    from ..scenes.io import load_scene
    from ..scenes.scene_json import load_scene_json_with_lane_graph, save_scene_json
    from ..common.outputs import check_output

    check_output(a.out, (a.scene,), force=a.force)
    if a.scene.endswith(".json"):
        metric, graph = load_scene_json_with_lane_graph(a.scene)
    else:
        rec = load_scene(a.scene, with_sensors=False)
        metric, graph = rec.metric, rec.lane_graph
    save_scene_json(a.out, metric, graph)
    print(f"exported {a.scene} -> {a.out}")
    return OK


def _cmd_export_navsim(a) -> int:
    from ..integrations.navsim_export import export_navsim

    fams = [f for x in a.families for f in x.split(",") if f]
    manifest = export_navsim(
        a.out,
        a.navsim_root,
        a.version,
        fams,
        a.train,
        a.val,
        a.test,
        a.seed,
        split_configs=not a.no_split_configs,
        log=lambda line: print(line, flush=True),
    )
    print(f"wrote {len(manifest['scenes'])} scenes, map {os.path.join(os.path.abspath(a.out), 'maps')}")
    return OK


def _register_export_navsim(sc) -> None:
    from ..integrations.navsim_export import DEFAULT_FAMILIES
    from ..integrations.navsim_splits import NAVSIM_VERSIONS

    x = sc.add_parser(
        "export-navsim",
        help="write a tiny NAVSIM dataset (OpenScene logs, sensor blobs, nuPlan GPKG maps) of synthetic scenes",
        description="Generate synthetic scenes and write them as a NAVSIM dataset that NAVSIM's own scripts read "
        "(docs/navsim.md, docs/navsim_v2.md). Needs geopandas, pyogrio, shapely and pillow.",
    )
    x.add_argument("--version", choices=NAVSIM_VERSIONS, default="v1.1", help="NAVSIM version (default v1.1)")
    x.add_argument("--out", required=True, help="dataset root (OPENSCENE_DATA_ROOT; maps in OUT/maps)")
    x.add_argument("--navsim-root", required=True, help="a COPY of NAVSIM (log names; split configs added)")
    x.add_argument("--families", nargs="+", default=list(DEFAULT_FAMILIES), help="space or comma separated")
    x.add_argument("--train", type=non_negative_int, default=1, help="train scenes per family")
    x.add_argument("--val", type=non_negative_int, default=1, help="val scenes (NAVSIM val_logs) in all")
    x.add_argument("--test", type=non_negative_int, default=1, help="test scenes per family")
    x.add_argument("--seed", type=int, default=0)
    x.add_argument("--no-split-configs", action="store_true", help="do not add the split YAMLs to --navsim-root")
    x.set_defaults(func=_cmd_export_navsim)


def register(sub) -> None:
    sc = sub.add_parser("scenes", help="generate, inspect, import and export scenes")
    sc = sc.add_subparsers(dest="scenes_command", required=True, metavar="SUBCOMMAND")
    g = sc.add_parser("generate", help="generate a seeded synthetic scenario suite")
    g.add_argument("--out", required=True)
    g.add_argument("--n", type=positive_int, default=200)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--families", nargs="*", help="subset of families (space or comma separated)")
    g.add_argument("--quiet", action="store_true")
    g.add_argument(
        "--two-stage",
        type=positive_int,
        metavar="K",
        help="navhard-style two-stage frames: per scene its previous frame (-0.5 s) and K perturbed second-stage "
        "pairs (+4.0 / +3.5 s) under two_stage/, and two_stage_mapping.yaml (implies --lane-graph)",
    )
    g.add_argument(
        "--lane-graph",
        action="store_true",
        help="also write each scene's lane graph (lane baselines for reactive IDM traffic; off: files as before)",
    )
    g.add_argument(
        "--force",
        action="store_true",
        help="--out holds scene files of another suite: remove them (scene files and manifest only) and regenerate",
    )
    g.set_defaults(func=_cmd_generate)
    s = sc.add_parser("show", help="summary table of a scene directory")
    s.add_argument("dir")
    s.set_defaults(func=_cmd_show)
    i = sc.add_parser("import-json", help="import a pdm-scene/1 JSON scene as a scene file")
    i.add_argument("file")
    i.add_argument("--out", required=True)
    i.add_argument("--force", action="store_true", help="overwrite an existing output file (never an input)")
    i.set_defaults(func=_cmd_import_json)
    e = sc.add_parser("export-json", help="export a scene file as pdm-scene/1 JSON")
    e.add_argument("scene")
    e.add_argument("--out", required=True)
    e.add_argument("--force", action="store_true", help="overwrite an existing output file (never an input)")
    e.set_defaults(func=_cmd_export_json)
    _register_export_navsim(sc)
