"""Turn a LocalWorld into a NAVSIM-shaped Scene + MetricScene, and generate seeded suites with a manifest.

Global placement: the local world is rotated by a random heading and shifted to UTM-like coordinates
(x ~ 3e5..7e5 m, y ~ 3.9e6..4.1e6 m), so float64 precision matters exactly as with real logs.
Scene layout: 4 history frames (t = -1.5 .. 0 s) and 10 future frames (0.5 .. 5.0 s) at 2 Hz; every history
frame carries a LiDAR point cloud (kerbs, lane-marking intensity) and rendered cam_l0 / cam_f0 / cam_r0 images
(``render.py``, ``cameras.py``); future frames have no sensors. Sensors draw their random numbers from a
generator seeded by the scene token, never from the scene generator's, so they do not change the metric scene.
The reference trajectory is PDM-Closed's plan (``navsim_drivedpo.planning``), as NAVSIM's metric caching
stores it (``reference_origin = "pdm_closed"``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import zlib
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..scenes.io import MANIFEST_NAME as MANIFEST
from ..scenes.io import SCENE_SUFFIX, SceneRecord, save_scene
from ..scenes.metric_scene import MetricScene
from .families import FAMILIES
from .frames import (  # noqa: F401  (re-exported: the frame records' API, used by two_stage.py and the exporters)
    NUM_FUTURE,
    NUM_HISTORY,
    Placement,
    attach_sensors,
    driving_command,
    frame_record,
    frame_token,
    lane_graph_of,
    navsim_v2_block,
)
from .world import LocalWorld

MAX_REDRAWS = 50


def world_to_record(
    world: LocalWorld, token: str, log_name: str, rng: np.random.Generator, with_sensors: bool = True
) -> SceneRecord:
    """The scene files' record of ``world``; ``with_sensors=False`` leaves the history sensors to
    :func:`attach_sensors` (the generator renders them only for an accepted draw). The record's lane graph is
    the world's (:func:`lane_graph_of`; written to the file only when the suite asks for it)."""
    place, t0_us = draw_placement(rng)
    return frame_record(world, token, log_name, place, t0_us, world.grid.i0, rng=rng, with_sensors=with_sensors)


def draw_placement(rng: np.random.Generator) -> Tuple[Placement, int]:
    """The local -> global placement and the time of t = 0 [us] of a scene (the generator's next draws)."""
    place = Placement(float(rng.uniform(3e5, 7e5)), float(rng.uniform(3.9e6, 4.1e6)), float(rng.uniform(-np.pi, np.pi)))
    t0_us = 1_620_000_000_000_000 + int(rng.integers(0, 10**12))
    return place, t0_us


def scene_token(seed: int, index: int, family: str) -> str:
    return hashlib.sha1(f"drivedpo-synthetic:{seed}:{index}:{family}".encode()).hexdigest()[:16]


# 70 / 15 / 15 within every family, interleaved so that small suites get every split early
SPLIT_PATTERN = tuple("test" if k in (3, 10, 17) else "val" if k in (6, 13, 19) else "train" for k in range(20))


def split_of(seed: int, family_index: int) -> str:
    """Split of the ``family_index``-th scene of a family: a fixed 70/15/15 pattern over every 20 scenes of
    each family (so every split holds every family), rotated by the seed."""
    return SPLIT_PATTERN[(family_index + 7 * seed) % len(SPLIT_PATTERN)]


def generate_scene(family: str, seed: int, index: int) -> SceneRecord:
    """The scene ``index`` of family ``family`` for suite seed ``seed`` (deterministic)."""
    return accepted_draw(family, seed, index)[0]


def accepted_draw(family: str, seed: int, index: int) -> Tuple[SceneRecord, LocalWorld, Dict[str, Any]]:
    """(record, world, scene generator state before the accepted world was drawn) of :func:`generate_scene`: the
    state replays the same draws on another time grid (``synthetic/two_stage.py``)."""
    if family not in FAMILIES:
        raise ValueError(f"family: unknown '{family}' (known: {', '.join(FAMILIES)})")
    rng = np.random.default_rng([seed, index, 1, zlib.crc32(family.encode())])
    token = scene_token(seed, index, family)
    for _ in range(MAX_REDRAWS):
        state = rng.bit_generator.state
        world = FAMILIES[family](rng)
        if world is None:
            continue
        record = world_to_record(world, token, f"synthetic-{family}-s{seed}", rng, with_sensors=False)
        if human_scores_safe(record.metric):
            attach_sensors(record.scene, world, token)
            return record, world, state
    raise RuntimeError(
        f"family '{family}' produced no safe human trajectory in {MAX_REDRAWS} draws (seed {seed}, index {index})"
    )


def human_scores_safe(metric: MetricScene) -> bool:
    """The human trajectory, tracked and scored exactly as a submission (PDM score, 8 poses at 0.5 s), has
    no at-fault collision and stays in the drivable area: the expert is safe by the metric it teaches."""
    from ..scoring import score_candidates

    r = score_candidates(metric, metric.human_trajectory[None], 0.5)
    return bool(r.nc[0] == 1.0 and r.dac[0] == 1.0)


def generate_suite(
    out_dir: str,
    n: int,
    seed: int = 0,
    families: Optional[Sequence[str]] = None,
    progress: bool = True,
    force: bool = False,
    lane_graph: bool = False,
    two_stage: int = 0,
) -> List[Dict]:
    """Write ``n`` scenes (families round-robin) under ``out_dir/<split>/`` and ``out_dir/manifest.json``.

    Resumable: scenes whose file exists are not regenerated (their content is determined by the seed). A folder
    holding scene files of another suite is refused unless ``force``, which removes its scene files first
    (``scenes.io.prepare_scene_dir``). ``lane_graph``: also write each scene's lane graph (off: the files are
    byte-identical to those of every earlier version). ``two_stage`` = K >= 1: navhard-style two-stage frames
    (``synthetic/two_stage.py``) -- for every scene its previous frame (t = -0.5 s) and K second-stage pairs
    (now2 at +4.0 s, previous2 at +3.5 s) under ``out_dir/two_stage/``, listed in the manifest with split
    ``"two_stage"`` (so no train / val / test selection, cache or anchor build sees them), every frame with its
    lane graph, and ``out_dir/two_stage_mapping.yaml`` (NAVSIM's ``reactive_all_mapping``). Returns the manifest
    entries."""
    from ..scenes.io import prepare_scene_dir

    fams = _check_suite_args(n, families, two_stage)
    plan = []
    for i in range(n):
        fam = fams[i % len(fams)]
        split = split_of(seed, i // len(fams))
        token = scene_token(seed, i, fam)
        plan.append((i, fam, split, token, os.path.join(split, token + SCENE_SUFFIX)))
    extra_files = _two_stage_plan(plan, two_stage)
    planned = [p[-1] for p in plan] + [f for fs in extra_files.values() for f in fs]
    prepare_scene_dir(out_dir, planned, force=force)
    os.makedirs(out_dir, exist_ok=True)
    entries, extra_entries, mapping = _write_scenes(out_dir, plan, extra_files, seed, progress, lane_graph, two_stage)
    manifest = {"format": "drivedpo-suite", "version": 1, "seed": seed, "n": n, "families": fams, "scenes": entries}
    _write_manifest(out_dir, manifest, two_stage, extra_entries, mapping)
    return manifest["scenes"]


def _check_suite_args(n: Any, families: Optional[Sequence[str]], two_stage: Any) -> List[str]:
    """The suite's families (all by default), after checking ``n``, ``two_stage`` and the family names."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"--n: the number of scenes must be a positive integer, got {n!r}")
    if isinstance(two_stage, bool) or not isinstance(two_stage, int) or two_stage < 0:
        raise ValueError(f"--two-stage: the number of second-stage pairs must be an integer >= 1, got {two_stage!r}")
    fams = list(families) if families else list(FAMILIES)
    for f in fams:
        if f not in FAMILIES:
            raise ValueError(f"--families: unknown family '{f}' (known: {', '.join(FAMILIES)})")
    return fams


def _two_stage_plan(plan: list, two_stage: int) -> Dict[str, List[str]]:
    """Per scene token, the files of its two-stage frames relative to the suite (previous frame, then per pair
    its now and previous frame), none without ``two_stage``."""
    from ..scenes.io import TWO_STAGE_DIR

    extra_files: Dict[str, List[str]] = {}
    if two_stage:
        from .two_stage import previous_token, synthetic_token

        for _, _, _, token, _ in plan:
            toks = [previous_token(token)] + [
                synthetic_token(token, j, role) for j in range(two_stage) for role in ("now", "previous")
            ]
            extra_files[token] = [os.path.join(TWO_STAGE_DIR, t + SCENE_SUFFIX) for t in toks]
    return extra_files


def _write_scenes(
    out_dir: str,
    plan: list,
    extra_files: Dict[str, List[str]],
    seed: int,
    progress: bool,
    lane_graph: bool,
    two_stage: int,
) -> tuple:
    """Write the planned scene files missing (and with ``two_stage`` their two-stage frames); returns
    ``(manifest entries of the scenes, entries of the two-stage frames, mapping items)``."""
    from tqdm import tqdm

    from ..scenes.io import TWO_STAGE_DIR

    entries, extra_entries, mapping = [], [], []
    for i, fam, split, token, rel in tqdm(plan, desc="scenes", unit="scene", disable=not progress):
        path = os.path.join(out_dir, rel)
        entry = {"token": token, "family": fam, "split": split, "index": i, "file": rel}
        if not two_stage:
            if not os.path.exists(path):
                rec = generate_scene(fam, seed, i)
                save_scene(path, rec if lane_graph else dataclasses.replace(rec, lane_graph=None))
        else:
            entry.update({"frame_type": "original", "stage": 1, "role": "now", "original_token": token, "time_s": 0.0})
            meta, item = _two_stage_files(out_dir, fam, seed, i, two_stage, path, extra_files[token])
            mapping.append(item)
            for f_rel, fields in zip(extra_files[token], meta):
                f_path = os.path.join(out_dir, f_rel)
                e = {"token": fields.pop("token"), "family": fam, "split": TWO_STAGE_DIR, "index": i, "file": f_rel}
                e.update({"bytes": os.path.getsize(f_path), "objects": _count_objects(f_path)})
                e.update(fields)
                e["original_split"] = split
                extra_entries.append(e)
        entry.update({"bytes": os.path.getsize(path), "objects": _count_objects(path)})
        # key order as every earlier manifest: token, family, split, index, file, bytes, objects (then the new ones)
        order = ["token", "family", "split", "index", "file", "bytes", "objects"]
        entries.append({k: entry[k] for k in order + [k for k in entry if k not in order]})
    return entries, extra_entries, mapping


def _write_manifest(out_dir: str, manifest: Dict[str, Any], two_stage: int, extra_entries: list, mapping: list) -> None:
    """``manifest.json`` (atomically) and, with ``two_stage``, the two-stage frames' entries and the mapping file
    (a mapping left from an earlier two-stage run is removed otherwise)."""
    from ..scenes.io import TWO_STAGE_DIR
    from .two_stage import MAPPING_FILE, mapping_yaml

    entries = manifest["scenes"]
    mapping_path = os.path.join(out_dir, MAPPING_FILE)
    if two_stage:
        manifest["scenes"] = entries + extra_entries
        manifest["two_stage"] = {
            "pairs": two_stage,
            "mapping": MAPPING_FILE,
            "frames_dir": TWO_STAGE_DIR,
            "originals": len(entries),
            "frames": len(entries) + len(extra_entries),
        }
        from ..common.atomic import atomic_write_text

        atomic_write_text(mapping_path, mapping_yaml(mapping))
    elif os.path.isfile(mapping_path):
        os.unlink(mapping_path)  # a suite without the option has no mapping (left from an earlier two-stage run)
    tmp = os.path.join(out_dir, MANIFEST + ".tmp")
    with open(tmp, "w") as fh:
        json.dump(manifest, fh, indent=1)
    os.replace(tmp, os.path.join(out_dir, MANIFEST))


def _has_lane_graph(path: str) -> bool:
    import zipfile

    with zipfile.ZipFile(path) as zf:
        return "lane_graph_speed_limits.npy" in zf.namelist()


def _two_stage_files(
    out_dir: str, family: str, seed: int, index: int, k: int, now_path: str, extra: List[str]
) -> Tuple[List[Dict[str, Any]], list]:
    """Write (or keep, when all exist and the now file has its lane graph) the now frame and the extra frames of
    one scene; returns (manifest fields of each extra frame in ``extra`` order, its mapping item)."""
    from ..scenes.io import load_scene
    from .two_stage import STAGE_TWO_NOW_S, STAGE_TWO_PREVIOUS_S, previous_token, synthetic_token

    paths = [os.path.join(out_dir, f) for f in extra]
    if all(os.path.exists(p) for p in paths) and os.path.exists(now_path) and _has_lane_graph(now_path):
        meta = []
        for p in paths:
            info = dict(load_scene(p, with_sensors=False).metric.extra["two_stage"])
            fields = {"token": os.path.basename(p)[: -len(SCENE_SUFFIX)], "frame_type": "original", "stage": 1}
            if info["stage"] == 2:
                fields["frame_type"], fields["stage"] = "synthetic", 2
            fields.update({"role": info["role"], "original_token": info["original_token"], "time_s": info["time_s"]})
            if "pair" in info:
                fields["pair"], fields["perturbation"] = info["pair"], info["perturbation"]
            meta.append(fields)
        token = scene_token(seed, index, family)
        pairs = [[synthetic_token(token, j, "now"), synthetic_token(token, j, "previous")] for j in range(k)]
        assert all(m["time_s"] in (-0.5, STAGE_TWO_NOW_S, STAGE_TWO_PREVIOUS_S) for m in meta)
        return meta, [token, previous_token(token), pairs]
    from .two_stage import generate_two_stage

    bundle = generate_two_stage(family, seed, index, k)
    save_scene(now_path, bundle.now)
    meta = []
    for f, p in zip(bundle.extra_frames(), paths):
        if os.path.basename(p) != f.token + SCENE_SUFFIX:
            raise RuntimeError(f"two-stage frame {f.token}: planned as {p}")
        save_scene(p, f.record)
        meta.append({"token": f.token, **f.manifest_fields(bundle.now.token)})
    return meta, bundle.mapping_entry()


def _count_objects(path: str) -> int:
    with np.load(path, allow_pickle=False) as z:
        return int(z["obj_sizes"].shape[0])
