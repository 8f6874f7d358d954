"""Caches are trusted only when checked (issue 15): consumers open caches verified (shard checksums, a checked
index, scorer version, vocabulary), every cached scene carries the sha256 of the scene file it was scored on,
a scene changed under the same token is rescored by `cache build` and refused by training and `verify`."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from navsim_drivedpo.caches import CacheCorruptError, CacheError, CacheStaleError, PDMSCache, build_cache, open_verified
from navsim_drivedpo.caches.format import SCENE_HASHES
from navsim_drivedpo.caches.verify import verify_cache
from navsim_drivedpo.cli.main import main
from navsim_drivedpo.scenes.io import list_scene_files, load_scene, save_scene

from relhelpers import suite_and_anchors


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """6 synthetic scenes, 64 anchors of the shipped vocabulary, a real-scorer cache (shards of 2 scenes)."""
    e = suite_and_anchors(tmp_path_factory.mktemp("trust"), 6)
    e["cache"] = str(e["dir"] / "cache")
    rep = build_cache(e["cache"], e["anchors"], scenes_dir=e["scenes"], shard_size=2, progress=False)
    assert rep.ok and rep.num_shards == 3
    return e


def _copy(src, dst):
    shutil.copytree(src, dst)
    return str(dst)


def _index(d):
    with open(os.path.join(d, "index.json")) as fh:
        return json.load(fh)


def _write_index(d, idx):
    with open(os.path.join(d, "index.json"), "w") as fh:
        json.dump(idx, fh)


@pytest.mark.slow
def test_every_cached_scene_carries_its_scene_hash(env):
    import hashlib

    files = {os.path.basename(p)[: -len(".scene.npz")]: p for p in list_scene_files(env["scenes"])}
    recorded = {}
    for e in _index(env["cache"])["shards"]:
        recorded.update(e[SCENE_HASHES])
    assert recorded == {t: hashlib.sha256(open(p, "rb").read()).hexdigest() for t, p in files.items()}
    assert verify_cache(env["cache"], scenes_dir=env["scenes"]) == []
    open_verified(env["cache"], env["anchors"], scene_files=files.values())


def test_zeroed_ep_bytes_are_refused_by_every_consumer(env, tmp_path):
    """Every EP byte zeroed (sizes unchanged): verify reports it, and the loader, open_verified and the agent's
    score-target builder refuse to read it (checksums on first read) instead of handing out EP = 0."""
    from navsim_drivedpo.agent.targets import ScoreTargetBuilder

    d = _copy(env["cache"], tmp_path / "c")
    n = PDMSCache(d).num_anchors
    for f in sorted(os.listdir(os.path.join(d, "shards"))):
        p = os.path.join(d, "shards", f)
        raw = np.fromfile(p, np.uint8).reshape(-1, 3 * n)
        raw[:, n:] = 0
        raw.tofile(p)
    problems = verify_cache(d)
    assert sum("sha256 mismatch" in p for p in problems) == 3, problems
    token = PDMSCache(d).tokens[0]
    for opener in (lambda: PDMSCache(d), lambda: open_verified(d)):
        with pytest.raises(CacheCorruptError, match="checksum mismatch"):
            opener().get(token)
    builder = ScoreTargetBuilder(n, pdms_cache_path=d)
    with pytest.raises(CacheCorruptError, match="checksum mismatch"):
        builder.source.get(token)


def _reorder_rows(idx):
    e = idx["shards"][0]
    e["tokens"] = e["tokens"][::-1]  # rows now answer for each other's token


def _swap_files(idx):
    a, b = idx["shards"][0], idx["shards"][1]
    a["file"], b["file"] = b["file"], a["file"]
    a["sha256"], b["sha256"] = b["sha256"], a["sha256"]  # consistent checksums: only the structure is wrong


def _token_in_two_shards(idx):
    a, b = idx["shards"][0], idx["shards"][1]
    b["tokens"] = sorted([a["tokens"][0]] + b["tokens"][1:])
    b[SCENE_HASHES] = {t: a[SCENE_HASHES].get(t) or b[SCENE_HASHES].get(t) for t in b["tokens"] + list(b["failed"])}


@pytest.mark.parametrize(
    "tamper,problem",
    [
        (_reorder_rows, "rows are not in token order"),
        (_swap_files, "file 'shards/shard-00001.bin' (expected 'shards/shard-00000.bin')"),
        (_token_in_two_shards, "in shards 0 and 1"),
    ],
    ids=["reordered_rows", "swapped_shard_files", "token_in_two_shards"],
)
def test_index_tamperings_that_verify_catches_are_refused_by_the_loader(env, tmp_path, tamper, problem):
    d = _copy(env["cache"], tmp_path / "c")
    idx = _index(d)
    tamper(idx)
    _write_index(d, idx)
    assert any(problem in p for p in verify_cache(d)), verify_cache(d)
    with pytest.raises(CacheCorruptError, match="the index does not describe this cache"):
        PDMSCache(d)


def test_scores_of_an_earlier_scorer_version_are_refused(env, tmp_path):
    d = _copy(env["cache"], tmp_path / "c")
    hp = os.path.join(d, "header.json")
    header = json.load(open(hp))
    for version, ok in (("drivedpo-pdms-1.0.0", False), ("external:gtrs-pickle", True), ("fake-hash-v1", True)):
        header["scorer_version"] = version
        json.dump(header, open(hp, "w"))
        if ok:
            open_verified(d)
        else:
            with pytest.raises(CacheError, match="scorer version 'drivedpo-pdms-1.0.0'.*rebuild"):
                open_verified(d)


def _change_scene(path):
    """The same token, another scene: the map moved 40 m to the side (the ego is off-road now)."""
    rec = load_scene(path)
    rec.metric.map.exteriors = [np.asarray(e) + np.array([0.0, 40.0]) for e in rec.metric.map.exteriors]
    save_scene(path, rec)


def test_a_scene_changed_under_the_same_token_is_rescored_and_refused_until_then(env, tmp_path, capsys):
    scenes = _copy(env["scenes"], tmp_path / "scenes")
    cache = _copy(env["cache"], tmp_path / "cache")
    files = list_scene_files(scenes)
    changed = files[0]
    token = os.path.basename(changed)[: -len(".scene.npz")]
    before = PDMSCache(cache).get(token)["pdms"]
    _change_scene(changed)
    # refused by verify --scenes and by consumers given the scene files (training does this)
    probs = verify_cache(cache, scenes_dir=scenes)
    assert any("1 scene(s) changed since they were scored" in p and token in p for p in probs), probs
    with pytest.raises(CacheStaleError, match="changed since they were scored"):
        open_verified(cache, scene_files=files)
    # `cache build` does not say "already complete": it rescores the changed scene's shard only
    argv = ["cache", "build", "--anchors", env["anchors"], "--out", cache, "--scenes", scenes, "--shard-size", "2"]
    assert main(argv + ["--quiet"]) == 0
    out = capsys.readouterr().out
    assert "(1 written, 2 already complete, resumed, 1 rescored: their scenes changed" in out, out
    after = PDMSCache(cache).get(token)["pdms"]
    assert np.max(np.abs(after - before)) > 0.3  # the stale cache was off by this much
    assert verify_cache(cache, scenes_dir=scenes) == []
    open_verified(cache, scene_files=files)
    # and the rescored cache is byte-identical to a fresh build on the changed scenes
    fresh = str(tmp_path / "fresh")
    build_cache(fresh, env["anchors"], scenes_dir=scenes, shard_size=2, progress=False)
    for f in ("index.json", "shards/shard-00000.bin", "shards/shard-00001.bin", "shards/shard-00002.bin"):
        assert open(os.path.join(cache, f), "rb").read() == open(os.path.join(fresh, f), "rb").read(), f


def test_caches_without_scene_hashes_stay_readable_and_are_upgraded_by_a_rebuild(env, tmp_path):
    """A cache written before scene hashes existed: readable (stats, export, PDMSCache), refused where scene
    files are checked (training, verify --scenes) with the remedy, and a `cache build` rerun rescores it to the
    same bytes, now with the hashes."""
    cache = _copy(env["cache"], tmp_path / "old")
    idx = _index(cache)
    for e in idx["shards"]:
        del e[SCENE_HASHES]
    _write_index(cache, idx)
    shards = {f: open(os.path.join(cache, "shards", f), "rb").read() for f in os.listdir(os.path.join(cache, "shards"))}
    c = PDMSCache(cache)
    assert len(c) == 6 and c.get(c.tokens[0])["pdms"].shape == (64,)
    files = list_scene_files(env["scenes"])
    with pytest.raises(CacheStaleError, match="record no scene hashes.*rerun 'drivedpo cache build'"):
        open_verified(cache, scene_files=files)
    assert any("record no scene hashes" in p for p in verify_cache(cache, scenes_dir=env["scenes"]))
    assert verify_cache(cache) == []  # without --scenes there is nothing to compare
    rep = build_cache(cache, env["anchors"], scenes_dir=env["scenes"], shard_size=2, progress=False)
    assert rep.shards_stale == 3 and rep.shards_built == 3
    assert {f: open(os.path.join(cache, "shards", f), "rb").read() for f in shards} == shards  # same scores
    open_verified(cache, scene_files=files)


def test_training_refuses_a_stale_or_corrupt_cache(env, tmp_path):
    from navsim_drivedpo.agent.config_loading import shipped_agent_yaml
    from navsim_drivedpo.training.trainer import StageConfig, TrainConfig, train

    scenes = _copy(env["scenes"], tmp_path / "scenes")
    cache = _copy(env["cache"], tmp_path / "cache")

    def cfg(out):
        return TrainConfig(
            scenes=scenes,
            pdms_cache=cache,
            out=str(tmp_path / out),
            agent=shipped_agent_yaml("drivedpo_agent_light"),
            agent_overrides={"vocabulary_path": env["anchors"]},
            train_split=None,
            batch_size=2,
            max_scenes=None,
            distill=StageConfig(epochs=1),
            dpo=StageConfig(epochs=1),
            progress=False,
        )

    _change_scene(list_scene_files(scenes)[0])
    with pytest.raises(CacheStaleError, match="changed since they were scored"):
        train(cfg("stale"), ["distill"])
    build_cache(cache, env["anchors"], scenes_dir=scenes, shard_size=2, progress=False)  # rescored
    p = os.path.join(cache, "shards", "shard-00001.bin")
    raw = bytearray(open(p, "rb").read())
    raw[-1] ^= 0xFF  # an EP byte: only the checksum sees it
    open(p, "wb").write(bytes(raw))
    with pytest.raises(CacheCorruptError, match="checksum mismatch"):
        train(cfg("corrupt"), ["distill"])


def test_a_fifo_as_header_or_index_never_hangs(env, tmp_path):
    """header.json / index.json replaced by a FIFO nobody writes to: refused at once (a child with a timeout, so
    that a regression fails instead of hanging), by the loader and by verify."""
    for name in ("header.json", "index.json"):
        d = _copy(env["cache"], tmp_path / name)
        os.unlink(os.path.join(d, name))
        os.mkfifo(os.path.join(d, name))
        code = (
            "from navsim_drivedpo.caches import CacheError, PDMSCache\n"
            "from navsim_drivedpo.caches.verify import verify_cache\n"
            f"p = verify_cache({d!r})\n"
            "assert len(p) == 1 and 'not a regular file' in p[0], p\n"
            "try:\n"
            f"    PDMSCache({d!r})\n"
            "except CacheError as e:\n"
            f"    assert 'not a regular file' in str(e) and {name!r} in str(e), e\n"
            "    print('ok')\n"
        )
        import subprocess
        import sys

        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and r.stdout.strip() == "ok", r.stdout + r.stderr


@pytest.mark.parametrize("metric_set", ["v1.1", "v2"])
@pytest.mark.parametrize("damage", ["flipped_byte", "truncated", "deleted"])
@pytest.mark.slow
def test_resume_over_a_damaged_shard_rebuilds_it_byte_identical(env, tmp_path, capsys, metric_set, damage):
    """`cache build` resumed over a shard that fails its checksum (a flipped byte: sizes unchanged), is truncated
    or is gone rebuilds that shard and says so (was: "3 already complete" over a shard every loader refuses); the
    result is byte-identical to an uninterrupted build (issue 23, item 3)."""
    argv = ["cache", "build", "--anchors", env["anchors"], "--scenes", env["scenes"], "--shard-size", "2", "--quiet"]
    argv += ["--metric-set", metric_set]
    fresh = str(tmp_path / "fresh")
    assert main(argv + ["--out", fresh]) == 0
    capsys.readouterr()
    cache = _copy(fresh, tmp_path / "cache")
    shard = os.path.join(cache, "shards", "shard-00001.bin")
    data = bytearray(open(shard, "rb").read())
    if damage == "flipped_byte":
        data[len(data) // 2] ^= 0xFF
        open(shard, "wb").write(bytes(data))
    elif damage == "truncated":
        open(shard, "wb").write(bytes(data[:-3]))
    else:
        os.remove(shard)
    assert verify_cache(cache) != []
    assert main(argv + ["--out", cache]) == 0
    out = capsys.readouterr().out
    assert "(1 written, 2 already complete, resumed, 1 rebuilt: missing, truncated or failing their sha256" in out, out
    assert verify_cache(cache, scenes_dir=env["scenes"]) == []
    for f in (
        "header.json",
        "index.json",
        "shards/shard-00000.bin",
        "shards/shard-00001.bin",
        "shards/shard-00002.bin",
    ):
        assert open(os.path.join(cache, f), "rb").read() == open(os.path.join(fresh, f), "rb").read(), f
