"""``drivedpo score``: PDM score (NAVSIM v1.1) or EPDMS (NAVSIM v2.2, ``--metric-set v2``) of an (N, T, 3) candidate
array on one scene (imports no torch).

v2 scores with the scorer object of ``--traffic`` (``scoring.scene_scorer.get_scorer``: ``scoring.v2.EPDM_SCORER``,
log replay, NAVSIM's one-stage default, or ``scoring.v2.reactive.REACTIVE_EPDM_SCORER``, ``--traffic reactive``: IDM
agents on the scene's lane graph) and writes every metric of its result (:data:`V2_FILE_KEYS`, docs/cli.md) and
its ``metric_set``."""

from __future__ import annotations

from .arg_types import finite_float
from ..scoring.metric_sets import SCORE_COLUMN, V2
from .exit_codes import OK

#: the pose interval ``--interval`` accepts (s): NAVSIM's are 0.1 and 0.5 s; below 1 ms or above 10 s a candidate is
#: no trajectory (1e-300 divided the horizon by zero)
MIN_INTERVAL_S = 0.001
MAX_INTERVAL_S = 10.0

#: per-candidate arrays of a v2 score file, in NAVSIM v2.2's ``PDMResults`` order (EC NaN without a previous frame)
V2_METRICS = V2.results_order + tuple(V2.optional)
#: every per-candidate array of a v2 score file; besides: ``unfiltered_<metric>`` (before the human-agent filter),
#: ``human_<metric>`` (the human trajectory's own, when the filter ran), ``reference_<metric>`` (PDM-Closed's: a
#: scalar, or one per candidate with reactive traffic), ``filtered`` (the metric names the filter reset),
#: ``metric_set`` "v2", ``traffic``, ``human_filter``, ``seconds``
V2_FILE_KEYS = V2_METRICS + (SCORE_COLUMN, "progress_raw")
TRAFFIC = ("non_reactive", "reactive")


def _cmd_score(a) -> int:
    if a.metric_set == "v2":
        return _score_v2(a)
    if a.traffic is not None or a.no_human_filter:
        raise ValueError("--traffic / --no-human-filter: only with --metric-set v2 (NAVSIM v1.1 has neither)")
    from ..scoring.files import score_files

    scene, n, res = score_files(a.scene, a.candidates, a.interval, a.out, force=a.force)
    print(
        f"scored {n} candidates of {scene.token} in {res.seconds:.3f} s -> {a.out} "
        f"(mean PDMS {float(res.score.mean()):.4f})"
    )
    return OK


def _load_scene(path: str, want_lane_graph: bool):
    """(MetricScene, LaneGraph or None) of a pdm-scene/1 JSON (by the ``.json`` suffix) or ``*.scene.npz`` file."""
    if path.endswith(".json"):
        from ..scenes.scene_json import load_scene_json, load_scene_json_with_lane_graph

        return load_scene_json_with_lane_graph(path) if want_lane_graph else (load_scene_json(path), None)
    from ..scenes.io import load_scene

    rec = load_scene(path, with_sensors=False)
    return rec.metric, rec.lane_graph


def _human_filter_note(scene, path: str, human_filter: bool) -> str:
    """How NAVSIM's human-agent filter applies to ``scene`` (one phrase); an original frame without the human
    trajectory is refused naming the file and what to add (NAVSIM's ``pdm_score`` fails there)."""
    v2 = scene.v2
    if not human_filter:
        return "off (--no-human-filter)"
    if v2 is None:
        return "off (no navsim_v2 block: no human trajectory, no ego history, HC = 1)"
    if v2.synthetic:
        return "off (synthetic frame)"
    if v2.human_trajectory is None:
        from ..common.errors import SceneFormatError

        raise SceneFormatError(
            path,
            "navsim_v2.human_trajectory",
            'missing on an original frame (scene_type "original"): NAVSIM v2.2 scores the logged human future there '
            'for its human-agent filter; add "human_trajectory": {"interval_s": 0.5, "poses": [[x, y, heading], '
            "... 8 rows: the human's rear axle at 0.5, 1.0, ..., 4.0 s in the ego frame]} to navsim_v2, or set "
            '"scene_type": "synthetic" (no filter), or score with --no-human-filter',
        )
    return "on"


def _save_v2(path: str, res, traffic: str, human_filter: bool, metric_set: str) -> None:
    import numpy as np

    from ..common.atomic import atomic_save_npz

    arrays = {k: np.asarray(getattr(res, k), np.float64) for k in V2_FILE_KEYS}
    arrays.update({f"unfiltered_{k}": np.asarray(v, np.float64) for k, v in res.unfiltered.items()})
    arrays.update({f"human_{k}": np.float64(v) for k, v in res.human.items()})
    arrays.update({f"reference_{k}": np.asarray(v, np.float64) for k, v in res.reference.items()})
    arrays["filtered"] = np.array(list(res.filtered), dtype=str)
    arrays["metric_set"] = np.array(metric_set)
    arrays["traffic"] = np.array(traffic)
    arrays["human_filter"] = np.array(bool(human_filter))
    arrays["seconds"] = np.float64(res.seconds)
    atomic_save_npz(path, **arrays)


def _score_v2(a) -> int:
    import numpy as np

    from ..common.outputs import check_output
    from ..scoring.files import load_candidates

    traffic = a.traffic or "non_reactive"
    human_filter = not a.no_human_filter
    check_output(a.out, (a.scene, a.candidates), force=a.force)
    scene, graph = _load_scene(a.scene, traffic == "reactive")
    note = _human_filter_note(scene, a.scene, human_filter)
    cands = load_candidates(a.candidates)
    from ..scoring.scene_scorer import get_scorer

    scorer = get_scorer("v2", traffic)
    options = {"human_filter": human_filter}
    try:
        if traffic == "reactive":
            if graph is None:
                raise ValueError(
                    f"{a.scene}: --traffic reactive needs the scene's lane graph (the IDM agents drive on it): the "
                    "lane_graph block of pdm-scene/1 JSON (docs/scene_json.md) or a scene file of scenes generate "
                    "--lane-graph"
                )
            try:
                res = scorer.score(scene, cands, a.interval, lane_graph=graph, **options)
            except RuntimeError as e:  # the IDM agents' own check; NAVSIM's raises the same on this scene
                raise ValueError(
                    f"{a.scene}: reactive traffic: {e} (a vehicle's lane baseline ends before or misses it; "
                    "NAVSIM's IDM agents fail the same way): check the lane_graph baselines"
                ) from None
        else:
            res = scorer.score(scene, cands, a.interval, **options)
    except ValueError as e:
        msg = str(e)
        raise ValueError(msg if msg.startswith(a.scene) else f"{a.candidates}: {msg}") from None
    _save_v2(a.out, res, traffic, human_filter, scorer.metric_set)
    traffic_words = "reactive IDM traffic" if traffic == "reactive" else "log replay (non-reactive)"
    print(
        f"scored {len(cands)} candidates of {scene.token} with EPDMS (NAVSIM v2.2, one stage, {traffic_words}) "
        f"in {res.seconds:.3f} s -> {a.out}"
    )
    reset = f", reset {', '.join(m.upper() for m in res.filtered)}" if res.filtered else ""
    ec = "" if np.isfinite(res.ec).any() else "; EC nan: no previous frame, left out of EPDMS"
    print(f"human-agent filter {note}{reset}{ec}")
    names = [V2.short_name(m) for m in V2_METRICS + (SCORE_COLUMN,)]
    means = [float(np.mean(getattr(res, k))) for k in V2_METRICS + (SCORE_COLUMN,)]
    print("      " + " ".join(f"{n:>6}" for n in names))
    print("mean  " + " ".join(f"{v:6.4f}" if np.isfinite(v) else f"{'nan':>6}" for v in means))
    return OK


def register(sub) -> None:
    s = sub.add_parser(
        "score", help="score an (N, T, 3) candidate array on one scene with the PDM score (v1.1) or EPDMS (v2)"
    )
    s.add_argument("--scene", required=True, help="*.scene.npz or pdm-scene/1 JSON")
    s.add_argument("--candidates", required=True, help=".npy of shape (N, T, 3), ego rear-axle frame")
    s.add_argument(
        "--interval",
        type=finite_float(MIN_INTERVAL_S, MAX_INTERVAL_S),
        required=True,
        help=f"seconds between poses (first pose at t = interval), in [{MIN_INTERVAL_S}, {MAX_INTERVAL_S}]",
    )
    s.add_argument(
        "--out",
        required=True,
        help="output .npz: v1.1 nc, dac, ddc, ep, ttc, c, score, progress_raw, seconds; v2 nc, dac, ddc, tlc, ep, "
        "ttc, lk, hc, ec, score, progress_raw, unfiltered_*, human_*, reference_*, filtered, seconds (docs/cli.md)",
    )
    s.add_argument(
        "--metric-set",
        choices=("v1.1", "v2"),
        default="v1.1",
        help="NAVSIM v1.1 PDMS (default) or NAVSIM v2.2 EPDMS, one stage (docs/metric_sets.md)",
    )
    s.add_argument(
        "--traffic",
        choices=TRAFFIC,
        default=None,
        help="with --metric-set v2: log replay (non_reactive, default, NAVSIM's one-stage) or reactive IDM agents "
        "on the scene's lane graph",
    )
    s.add_argument(
        "--no-human-filter",
        action="store_true",
        help="with --metric-set v2: no human-agent filter (NAVSIM's human_penalty_filter off)",
    )
    s.add_argument("--force", action="store_true", help="overwrite an existing output file (never an input)")
    s.set_defaults(func=_cmd_score)
