"""NAVSIM v2.2 data from a two-stage suite of our generator (``drivedpo scenes generate --two-stage K``).

``make_two_stage_v2.py`` made its stage-two frames by shifting copies of the stage-one scenes (same time, 0.3 m);
this script converts the generator's realistic navhard-style frames (docs/scene_model.md "Two-stage frames":
previous at -0.5 s, K perturbed pairs now2 / previous2 at +4.0 / +3.5 s, sensors rendered from the perturbed
ego) into what NAVSIM v2.2's own two-stage pipeline reads, so that its metric caching, ``run_pdm_score.py`` and
``run_create_submission_pickle.py`` run on the same frames as ``drivedpo evaluate --two-stage``:

* ``DATA/navsim_logs/<split>/<log>.pkl``: one OpenScene log per original scene, 15 frames 0.5 s apart from
  -2.0 to +5.0 s: the previous record's first frame (-2.0 s) and the now record's 14 frames (-1.5 .. +5.0 s), so
  that the now frame (t = 0, index 4) AND the previous frame (-0.5 s, index 3) are frames of the log, each with
  4 history + 8 future frames (NAVSIM's ``split_list`` windows; the filter's ``tokens`` pick the two). Frame
  tokens are the generator's (the now and previous records share their tokens as frames of one log).
  Log name ``<suite log name>-<now token>`` (the suite's log names are per family, not per scene).
* ``DATA/sensor_blobs/<split>/<log>/CAM_*/<token>.jpg``, ``MergedPointCloud/<token>.pcd``: the history sensors of
  both records (the frames they share: the now record's renderings).
* ``DATA/navhard_two_stage/synthetic_scene_pickles/<token>.pkl`` (NAVSIM's default ``synthetic_scenes_path``):
  per second-stage frame a NAVSIM ``Scene`` (``Scene.from_scene_dict_list`` of the record's frames, 4 history + 8
  future, its own ego states, objects, traffic lights and route, then ``Scene.save_to_disk``) whose
  ``initial_token`` and ``scene_token`` are the generator's 17-hex token (the file stem is the token NAVSIM uses),
  ``log_name`` the original's log, ``corresponding_original_scene`` the final frame token of the original scene
  at the same time (now2 at +4.0 s: the now scene's frame +4.0 s; previous2 at +3.5 s: the previous scene's
  final frame, +3.5 s; NAVSIM's filter loads a synthetic scene through it) and
  ``corresponding_original_initial_token`` that original scene's current frame.
* ``DATA/navhard_two_stage/sensor_blobs/<log>/<token>/CAM_*/<frame token>.jpg`` (the default
  ``synthetic_sensor_path``; one folder per synthetic scene: the history renderings of now2 and previous2 share
  frame tokens but are rendered per scene): the record's 4 history frames.
* ``DATA/maps``: the GPKG of every original's world (``navsim_drivedpo.integrations.openscene_map.MapBuilder``)
  with the lane graph's speed limits (``--speed-limits lane-graph``, default: the limits our reactive IDM traffic
  uses) or ``drivedpo scenes export-navsim``'s 15 / 10 m/s (``e2e``).
* the split ``<split>`` (``data_split: <split>``, ``reactive_all_mapping`` = the suite's
  ``two_stage_mapping.yaml``) and its scene filter (the originals as ``tokens``, ``include_synthetic_scenes: true``,
  the synthetic tokens as ``reactive_synthetic_initial_tokens``) added to the NAVSIM copy;
  ``DATA/token_map.json``: {NAVSIM token: suite token} (the identity: our tokens are already 16 / 17 hex).

Run in the NAVSIM v2.2 environment (NAVSIM, nuPlan and the package importable; NUPLAN_MAPS_ROOT = DATA/maps):

    python dev/navsim_e2e/make_two_stage_suite_v2.py --suite SUITE --data DATA --navsim-root $NAVSIM_DEVKIT_ROOT
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import sys
from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(HERE)))

from navsim_drivedpo.integrations.openscene_logs import scene_to_log  # noqa: E402
from navsim_drivedpo.integrations.openscene_map import LOCATION, MapBuilder  # noqa: E402

SPLIT = "e2e_suite_two_stage"
NUM_HISTORY, NUM_FUTURE = 4, 8
FILTER = """# dev/navsim_e2e/make_two_stage_suite_v2.py: the suite's original frames (now, previous;
# 4 history + 8 future) and their second-stage synthetic frames
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: {nh}
num_future_frames: {nf}
frame_interval: 1
has_route: true

max_scenes: null
log_names: null
tokens:
{originals}
include_synthetic_scenes: true
synthetic_scene_tokens: null
non_reactive_synthetic_initial_tokens: []
reactive_synthetic_initial_tokens:
{synthetic}
"""
SPLIT_YAML = """# dev/navsim_e2e/make_two_stage_suite_v2.py: a two-stage suite of drivedpo's generator
# (NAVSIM v2.2 run_pdm_score.py)
defaults:
  - scene_filter: {split}

data_split: {split}
{mapping}"""


def replay_world(family: str, seed: int, index: int):
    """(extended-grid world, placement) of the suite's scene, replayed as ``synthetic.two_stage`` does."""
    from navsim_drivedpo.synthetic.families import FAMILIES
    from navsim_drivedpo.synthetic.generator import accepted_draw, draw_placement
    from navsim_drivedpo.synthetic.world import extended_grid

    _, _, state = accepted_draw(family, seed, index)
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    ext = FAMILIES[family](rng, extended_grid())
    place, _ = draw_placement(rng)
    return ext, place


def read_mapping(path: str) -> List[list]:
    import yaml

    with open(path) as fh:
        return yaml.safe_load(fh)["reactive_all_mapping"]


def relink(frames: List[Dict], log_name: str) -> List[Dict]:
    """One log's frames: consecutive indices, prev / next links, the log's name and scene token."""
    for k, f in enumerate(frames):
        f["frame_idx"] = k
        f["log_name"] = log_name
        f["scene_name"] = f"{log_name}-{frames[0]['scene_token']}"
        f["scene_token"] = frames[0]["scene_token"]
        f["sample_prev"] = frames[k - 1]["token"] if k > 0 else None
        f["sample_next"] = frames[k + 1]["token"] if k + 1 < len(frames) else None
    return frames


def main(argv: Sequence[str] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", required=True, help="a suite of `drivedpo scenes generate --two-stage K`")
    ap.add_argument("--data", required=True, help="OPENSCENE_DATA_ROOT to write (maps in DATA/maps)")
    ap.add_argument("--navsim-root", required=True, help="the COPY of NAVSIM v2.2 that gets the split configs")
    ap.add_argument("--split", default=SPLIT)
    ap.add_argument("--speed-limits", choices=("lane-graph", "e2e"), default="lane-graph")
    args = ap.parse_args(argv)

    from navsim.common.dataclasses import Scene, SceneMetadata, SensorConfig

    from navsim_drivedpo.scenes.io import load_scene

    suite, data = Path(args.suite), Path(args.data)
    manifest = json.loads((suite / "manifest.json").read_text())
    entries = {e["token"]: e for e in manifest["scenes"]}
    mapping = read_mapping(str(suite / manifest["two_stage"]["mapping"]))
    for sub in ("navsim_logs", "sensor_blobs", "maps", "navhard_two_stage"):
        shutil.rmtree(data / sub, ignore_errors=True)
    logs_dir = data / "navsim_logs" / args.split
    syn_root = data / "navhard_two_stage"
    syn_scenes = syn_root / "synthetic_scene_pickles"
    for d in (logs_dir, syn_scenes, syn_root / "sensor_blobs"):
        d.mkdir(parents=True)
    mb = MapBuilder()
    grey: Dict = {}
    config = SensorConfig.build_all_sensors(include=list(range(NUM_HISTORY)))
    originals: List[str] = []
    synthetic: List[str] = []
    token_map: Dict[str, str] = {}
    ids = {}  # the map first (NAVSIM's Scene builds its map API)
    for now_tok, _, _ in mapping:
        e = entries[now_tok]
        world, place = replay_world(e["family"], int(manifest["seed"]), int(e["index"]))
        g = load_scene(str(suite / e["file"]), with_sensors=False).lane_graph
        limits = None
        if args.speed_limits == "lane-graph":
            limits = {t: float(v) for t, v in zip(g.tokens, np.asarray(g.speed_limits, np.float64))}
        ids[now_tok] = (mb.add_scene(world, place, limits), dict(mb.last_connectors))
    mb.write(str(data / "maps"))
    for now_tok, prev_tok, pairs in mapping:
        e = entries[now_tok]
        now = load_scene(str(suite / e["file"]))
        prev = load_scene(str(suite / entries[prev_tok]["file"]))
        rb_ids, lights = ids[now_tok]
        log_name = f"{now.scene.scene_metadata.log_name}-{now_tok}"
        # previous first: the frames both records hold get the now record's sensor blobs
        prev_frames = scene_to_log(prev, rb_ids, log_name, args.split, str(data), grey, lights)
        now_frames = scene_to_log(now, rb_ids, log_name, args.split, str(data), grey, lights)
        frames = relink(prev_frames[:1] + now_frames, log_name)
        if frames[NUM_HISTORY]["token"] != now_tok or frames[NUM_HISTORY - 1]["token"] != prev_tok:
            raise RuntimeError(f"{now_tok}: the log's frames 3 / 4 are not previous / now")
        if prev_frames[1]["token"] != now_frames[0]["token"]:
            raise RuntimeError(f"{now_tok}: the previous and now records do not share their frames")
        with open(logs_dir / f"{log_name}.pkl", "wb") as fh:
            pickle.dump(frames, fh)
        originals += [now_tok, prev_tok]
        # final frames of the original scenes at the second-stage times (+4.0 s: now's, +3.5 s: previous's)
        final = {
            "now": frames[NUM_HISTORY + NUM_FUTURE]["token"],
            "previous": frames[NUM_HISTORY - 1 + NUM_FUTURE]["token"],
        }
        initial = {"now": now_tok, "previous": prev_tok}
        for pair in pairs:
            for role, tok in zip(("now", "previous"), pair):
                rec = load_scene(str(suite / entries[tok]["file"]))
                if not entries[tok].get("frame_type") == "synthetic" or rec.scene.frames[NUM_HISTORY - 1].token != tok:
                    raise RuntimeError(f"{tok}: not a synthetic frame of the suite")
                fdicts = scene_to_log(rec, rb_ids, f"{log_name}/{tok}", "", str(syn_root), grey, lights)
                fdicts = fdicts[: NUM_HISTORY + NUM_FUTURE]
                for f in fdicts:
                    f["log_name"] = log_name
                    f["scene_token"] = tok
                scene = Scene.from_scene_dict_list(fdicts, syn_root / "sensor_blobs", NUM_HISTORY, NUM_FUTURE, config)
                scene.scene_metadata = SceneMetadata(
                    log_name=log_name,
                    scene_token=tok,
                    map_name=LOCATION,
                    initial_token=tok,
                    num_history_frames=NUM_HISTORY,
                    num_future_frames=NUM_FUTURE,
                    corresponding_original_scene=final[role],
                    corresponding_original_initial_token=initial[role],
                )
                scene.save_to_disk(syn_scenes)
                synthetic.append(tok)
        print(f"{log_name}: now {now_tok} previous {prev_tok} -> {len(pairs)} synthetic pairs", flush=True)
    token_map = {t: t for t in originals + synthetic}
    (data / "token_map.json").write_text(json.dumps(token_map, indent=1))
    cfg = Path(args.navsim_root) / "navsim/planning/script/config/common/train_test_split"
    if (Path(args.navsim_root) / ".git").exists():
        raise ValueError(f"{args.navsim_root}: a git checkout; give a copy")
    (cfg / "scene_filter" / f"{args.split}.yaml").write_text(
        FILTER.format(
            nh=NUM_HISTORY,
            nf=NUM_FUTURE,
            originals="\n".join(f"  - '{t}'" for t in originals),
            synthetic="\n".join(f"  - '{t}'" for t in synthetic),
        )
    )
    mapping_text = (suite / manifest["two_stage"]["mapping"]).read_text()
    (cfg / f"{args.split}.yaml").write_text(SPLIT_YAML.format(split=args.split, mapping=mapping_text))
    print(
        f"wrote {len(originals)} original and {len(synthetic)} synthetic scenes ({len(mapping)} logs) to {data}; "
        f"split {args.split}, speed limits {args.speed_limits}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
