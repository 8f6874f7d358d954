"""A tiny but real NAVSIM dataset from synthetic scenes (``drivedpo scenes export-navsim``).

:func:`export_navsim` writes, in the formats NAVSIM and nuplan-devkit read, so that NAVSIM's own scripts
(``run_metric_caching.py``, ``run_training.py``, ``run_pdm_score.py`` / ``run_pdm_score_one_stage.py``,
``run_create_submission_pickle.py``) run on it unchanged:

* ``OUT/navsim_logs/<split>/<log>.pkl``: one OpenScene log per scene, a list of 14 frame dicts (4 history + 10
  future at 2 Hz; :mod:`.openscene_logs`). NAVSIM's log format is a pickle; these files are written, never read,
  by this package.
* ``OUT/sensor_blobs/<split>/<log>/CAM_*/<token>.jpg`` and ``MergedPointCloud/<token>.pcd`` for the 4 history
  frames (as NAVSIM's test splits ship them).
* ``OUT/maps/``: the nuPlan GPKG maps of the scenes' roads (:mod:`.openscene_map`).
* ``OUT/manifest.json``: seed, families, NAVSIM version and per scene its split, family, generator index, log
  name, log kind and current-frame token.
* with ``split_configs``: the splits ``e2e_tiny_trainval`` / ``e2e_tiny_test`` added to the NAVSIM copy
  ``navsim_root`` (:mod:`.navsim_splits`); the log names come from its log-split lists either way.

The scenes are the generator's (``synthetic.generator.accepted_draw``: family, seed, index), in this order:
``train`` scenes per family (NAVSIM ``train_logs``), ``val`` scenes in all spread over the families
(``val_logs``), both in ``e2e_tiny_trainval``; ``test`` scenes per family (``test_logs``) in ``e2e_tiny_test``;
the generator index counts up over all of them.

``version="v2"`` (NAVSIM v2.2) writes on top of v1.1: each frame's ``traffic_lights`` are the scene's
``(lane-connector fid, is_red)`` pairs (v2 scores TLC); the sensors of frame 4 are rendered too (the current frame
of a log's second 13-frame scene); the split configs carry v2.2's ``SceneFilter`` fields.

Needs geopandas, pyogrio, shapely and pillow (not NAVSIM).
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from ..common.atomic import atomic_write_bytes, atomic_write_text
from .navsim_splits import LOG_KINDS, NAVSIM_VERSIONS, navsim_log_names, write_split_configs

# numpy, the generator and the writers are imported when a dataset is written: `drivedpo --help` reads
# DEFAULT_FAMILIES without them

DEFAULT_FAMILIES = ("lead_braking", "overtake_oncoming", "narrow_curve", "multilane_lane_change", "intersection")
TRAINVAL, TEST = "e2e_tiny_trainval", "e2e_tiny_test"


def plan_scenes(families: Sequence[str], train: int, val: int, test: int) -> List[Tuple[str, str, int, str]]:
    """(split, family, generator index, NAVSIM log kind) of every scene, in writing order."""
    for name, n in (("--train", train), ("--val", val), ("--test", test)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"{name}: the number of scenes must be an integer >= 0, got {n!r}")
    if not families:
        raise ValueError("--families: at least one family")
    plan = []
    idx = 0
    for f in families:
        for _ in range(train):
            plan.append((TRAINVAL, f, idx, "train_logs"))
            idx += 1
    for j in range(val):
        plan.append((TRAINVAL, families[j % len(families)], idx, "val_logs"))
        idx += 1
    for f in families:
        for _ in range(test):
            plan.append((TEST, f, idx, "test_logs"))
            idx += 1
    if not plan:
        raise ValueError("--train / --val / --test: no scenes to write (all 0)")
    return plan


def generate(family: str, seed: int, index: int):
    """(SceneRecord with history sensors, LocalWorld, Placement) of the generator's scene ``index`` of
    ``family`` (``synthetic.generator.accepted_draw``; the placement replayed from the accepted draw)."""
    from ..synthetic.families import FAMILIES
    from ..synthetic.generator import accepted_draw, draw_placement

    import numpy as np

    record, world, state = accepted_draw(family, seed, index)
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    FAMILIES[family](rng)  # the accepted world's draws: the placement is drawn right after them
    place, _ = draw_placement(rng)
    return record, world, place


def render_fifth_frame(scene, world) -> None:
    """Render the sensors of frame 4 (t = +0.5 s) too, the current frame of a log's second 13-frame scene (v2's
    test split). The first four frames keep theirs (``history_sensors`` seeds each frame by its position)."""
    from ..common import dataclasses as nd
    from ..synthetic.render import history_sensors
    from ..synthetic.world import FRAME_IDX

    pc, cams = history_sensors(world, scene.scene_metadata.initial_token, FRAME_IDX[:5])[4]
    scene.frames[4].lidar = nd.Lidar(pc)
    scene.frames[4].cameras = nd.Cameras(**cams)


def _check_families(families: Sequence[str]) -> None:
    from ..synthetic.families import FAMILIES

    for f in families:
        if f not in FAMILIES:
            raise ValueError(f"--families: unknown family {f!r} (known: {', '.join(FAMILIES)})")


def export_navsim(
    out: str,
    navsim_root: str,
    version: str = "v1.1",
    families: Sequence[str] = DEFAULT_FAMILIES,
    train: int = 1,
    val: int = 1,
    test: int = 1,
    seed: int = 0,
    split_configs: bool = True,
    log: Optional[Callable[[str], None]] = print,
) -> Dict:
    """Write the dataset (module docstring) to ``out``, replacing its ``navsim_logs``, ``sensor_blobs`` and
    ``maps`` folders; returns the manifest. ``log``: called with one line per scene and per split config."""
    if version not in NAVSIM_VERSIONS:
        raise ValueError(f"--version: unknown NAVSIM version {version!r} (known: {', '.join(NAVSIM_VERSIONS)})")
    fams = list(families)
    _check_families(fams)
    plan = plan_scenes(fams, train, val, test)
    counts = {k: sum(p[3] == k for p in plan) for k in LOG_KINDS}
    names = {k: iter(navsim_log_names(navsim_root, k, n)) for k, n in counts.items() if n}
    if split_configs and os.path.isdir(os.path.join(navsim_root, ".git")):
        raise ValueError(f"{navsim_root}: a git checkout; give a copy (e.g. a `git archive` extract)")
    from .openscene_logs import scene_to_log
    from .openscene_map import MapBuilder

    say = log or (lambda _line: None)
    out = os.path.abspath(out)
    for sub in ("navsim_logs", "sensor_blobs", "maps"):
        shutil.rmtree(os.path.join(out, sub), ignore_errors=True)
    mb = MapBuilder()
    grey: Dict = {}
    scenes = []
    for split, fam, i, kind in plan:
        record, world, place = generate(fam, seed, i)
        rb_ids = mb.add_scene(world, place)
        log_name = next(names[kind])
        lights = None
        if version == "v2":
            lights = mb.last_connectors
            render_fifth_frame(record.scene, world)
        frames = scene_to_log(record, rb_ids, log_name, split, out, grey, lights)
        atomic_write_bytes(os.path.join(out, "navsim_logs", split, log_name + ".pkl"), pickle.dumps(frames))
        scenes.append(dict(split=split, family=fam, index=i, log=log_name, kind=kind, token=frames[3]["token"]))
        say(f"{split:18s} {kind:10s} {fam:22s} {log_name}  token {frames[3]['token']}")
    mb.write(os.path.join(out, "maps"))
    manifest = dict(seed=seed, families=fams, navsim_version=version, scenes=scenes)
    atomic_write_text(os.path.join(out, "manifest.json"), json.dumps(manifest, indent=1))
    for p in write_split_configs(navsim_root, version) if split_configs else []:
        say(f"split config: {p}")
    return manifest
