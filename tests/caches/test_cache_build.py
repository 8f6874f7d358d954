import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from cachehelpers import FAKE, assert_same_dir, make_anchors
from navsim_drivedpo.caches import CacheError, PDMSCache, build_cache, verify_cache
from navsim_drivedpo.caches.writer import CacheWriter
from navsim_drivedpo.caches.format import EP_SCALE, INDEX_NAME, load_anchors
from fault_injection import FAKE_BAD, fake_scores

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _build(out, env, **kw):
    kw.setdefault("shard_size", env["shard_size"])
    kw.setdefault("score_fn", FAKE)
    kw.setdefault("progress", False)
    return build_cache(out, env["a40"], scenes_dir=env["scenes"], **kw)


@pytest.mark.slow
def test_values_match_scorer(cache_env):
    c = PDMSCache(cache_env["ref"])
    assert len(c) == 10 and c.num_anchors == 48 and c.interval_s == 0.1 and c.scorer_version == "fake-hash-v1"
    poses = load_anchors(cache_env["a40"]).poses
    for t in c.tokens[:3]:
        want = fake_scores(t, poses)
        got = c.get(t)
        for m in ("nc", "dac", "ddc", "ttc", "c"):
            np.testing.assert_array_equal(got[m], getattr(want, m))
        assert np.max(np.abs(got["ep"] - want.ep)) <= 0.5 / EP_SCALE
        assert np.max(np.abs(got["pdms"] - want.score)) <= 1e-3
    hdr = json.load(open(os.path.join(cache_env["ref"], "header.json")))
    assert hdr["anchors"]["sha256"] == c.vocab_hash == load_anchors(cache_env["a40"]).sha256
    assert hdr["plan"]["num_shards"] == 4 and hdr["source"]["kind"] == "scenes"


@pytest.mark.slow
def test_worker_count_determinism(cache_env, tmp_path):
    r = _build(str(tmp_path / "w2"), cache_env, workers=2)
    assert r.ok and r.shards_built == 4
    assert_same_dir(cache_env["ref"], str(tmp_path / "w2"))


def test_rerun_complete_is_noop(copy_ref, cache_env):
    d = copy_ref()
    r = _build(d, cache_env)
    assert r.resumed and r.shards_built == 0 and r.shards_skipped == 4 and r.scenes_scored == 0
    assert_same_dir(cache_env["ref"], d)


def test_two_hz_vocabulary(cache_env, tmp_path):
    r = build_cache(
        str(tmp_path / "c8"), cache_env["a8"], scenes_dir=cache_env["scenes"], score_fn=FAKE, progress=False
    )
    c = PDMSCache(str(tmp_path / "c8"))
    assert r.ok and c.interval_s == 0.5 and c.vocab_shape == (48, 8, 3) and r.num_shards == 1


def test_failure_recorded_retried_and_exit_code(cache_env, tmp_path, monkeypatch):
    from navsim_drivedpo.cli import main

    tok = sorted(PDMSCache(cache_env["ref"]).tokens)[4]
    d = str(tmp_path / "f")
    monkeypatch.setenv("DRIVEDPO_FAKE_SCORER_FAIL", tok)
    r = _build(d, cache_env)
    assert list(r.failed) == [tok] and "forced failure" in r.failed[tok]
    c = PDMSCache(d)
    assert tok not in c and len(c) == 9 and tok in c.failed
    with pytest.raises(KeyError, match=f"{tok}.*scoring failed.*forced failure"):
        c.get(tok)
    probs = verify_cache(d)
    assert any(tok in p and "failed" in p for p in probs)
    # the CLI reports the failure and exits non-zero
    rc = main(
        [
            "cache",
            "build",
            "--anchors",
            cache_env["a40"],
            "--scenes",
            cache_env["scenes"],
            "--out",
            d,
            "--shard-size",
            "3",
            "--scorer",
            FAKE,
            "--quiet",
        ]
    )
    assert rc == 1
    # the failed shard is retried on the next run; fixed, the cache equals a clean build
    monkeypatch.delenv("DRIVEDPO_FAKE_SCORER_FAIL")
    r = _build(d, cache_env)
    assert r.ok and r.shards_built == 1 and r.shards_skipped == 3
    assert_same_dir(cache_env["ref"], d)


def test_bad_scorer_values_fail_the_scene(cache_env, tmp_path):
    r = _build(str(tmp_path / "b"), cache_env, score_fn=FAKE_BAD)
    assert len(r.failed) == 10
    assert all("NC value 0.3 at anchor 0" in why for why in r.failed.values())


def test_score_inconsistent_with_formula_fails(cache_env, tmp_path):
    def bad(ms, cand, dt):
        s = fake_scores(ms.token, cand)
        s.score = s.score * 0.9 + 0.05
        return s

    bad.SCORER_VERSION = "bad-score"
    r = _build(str(tmp_path / "b"), cache_env, score_fn=bad)
    assert len(r.failed) == 10 and all("disagrees with NC*DAC" in w for w in r.failed.values())


def test_mismatch_refused(copy_ref, cache_env, tmp_path):
    from navsim_drivedpo.cli import main

    d = copy_ref()
    other = str(tmp_path / "other.npy")
    np.save(other, make_anchors(48, 40, seed=9))
    with pytest.raises(CacheError, match="refusing.*anchor vocabulary differs"):
        build_cache(d, other, scenes_dir=cache_env["scenes"], score_fn=FAKE, shard_size=3, progress=False)

    def v2(ms, cand, dt):
        return fake_scores(ms.token, cand)

    v2.SCORER_VERSION = "fake-hash-v2"
    with pytest.raises(CacheError, match="scorer version differs.*'fake-hash-v1'.*'fake-hash-v2'"):
        _build(d, cache_env, score_fn=v2)
    with pytest.raises(CacheError, match="shard size differs"):
        _build(d, cache_env, shard_size=4)
    fewer = str(tmp_path / "fewer")
    shutil.copytree(cache_env["scenes"], fewer)
    os.unlink(sorted(os.path.join(r, f) for r, _, fs in os.walk(fewer) for f in fs if f.endswith(".scene.npz"))[0])
    with pytest.raises(CacheError, match="scene set differs.*10 scenes.*9"):
        build_cache(d, cache_env["a40"], scenes_dir=fewer, score_fn=FAKE, shard_size=3, progress=False)
    rc = main(
        [
            "cache",
            "build",
            "--anchors",
            other,
            "--scenes",
            cache_env["scenes"],
            "--out",
            d,
            "--shard-size",
            "3",
            "--scorer",
            FAKE,
            "--quiet",
        ]
    )
    assert rc == 2
    assert_same_dir(cache_env["ref"], d)  # nothing was touched


def test_refuses_foreign_nonempty_dir(cache_env, tmp_path):
    d = tmp_path / "x"
    d.mkdir()
    (d / "notes.txt").write_text("hello")
    with pytest.raises(CacheError, match="not a PDMS cache"):
        _build(str(d), cache_env)


def test_half_written_shard_is_never_trusted(copy_ref, cache_env):
    d = copy_ref()
    # simulate a crash after writing shard 2 (garbage, truncated) but before recording it, plus a stray temp file
    idx_path = os.path.join(d, INDEX_NAME)
    idx = json.load(open(idx_path))
    idx["shards"] = [s for s in idx["shards"] if s["id"] != 2]
    idx["complete"] = False
    open(idx_path, "w").write(json.dumps(idx))
    open(os.path.join(d, "shards", "shard-00002.bin"), "wb").write(b"\x00" * 17)
    open(os.path.join(d, "shards", ".tmp-abc"), "wb").write(b"partial")
    with pytest.raises(CacheError, match="has not finished"):
        PDMSCache(d)
    assert any("not recorded" in p for p in verify_cache(d)) and any("temporary" in p for p in verify_cache(d))
    r = _build(d, cache_env)
    assert r.shards_built == 1
    assert_same_dir(cache_env["ref"], d)


def test_crash_between_shard_and_index(cache_env, tmp_path, monkeypatch):
    d = str(tmp_path / "crash")
    calls = {"n": 0}
    orig = CacheWriter._write_index

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == 3:  # 1 = initial index, 2 = shard 0, 3 = shard 1 (its file is already in place)
            raise KeyboardInterrupt("simulated kill")
        orig(self)

    monkeypatch.setattr(CacheWriter, "_write_index", flaky)
    with pytest.raises(KeyboardInterrupt):
        _build(d, cache_env)
    monkeypatch.setattr(CacheWriter, "_write_index", orig)
    assert len(json.load(open(os.path.join(d, INDEX_NAME)))["shards"]) == 1
    r = _build(d, cache_env)
    assert r.resumed and r.shards_built == 3
    assert_same_dir(cache_env["ref"], d)


def _index_shards(d):
    try:
        return len(json.load(open(os.path.join(d, INDEX_NAME)))["shards"])
    except (OSError, ValueError):
        return 0


def _cli(d, env, workers, extra_env):
    cmd = [
        sys.executable,
        "-m",
        "navsim_drivedpo.cli",
        "cache",
        "build",
        "--anchors",
        env["a40"],
        "--scenes",
        env["scenes"],
        "--out",
        d,
        "--shard-size",
        str(env["shard_size"]),
        "--scorer",
        FAKE,
        "--workers",
        str(workers),
    ]
    e = dict(os.environ, **extra_env)
    return subprocess.Popen(
        cmd, cwd=ROOT, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )


def _kill_group(p):
    os.killpg(p.pid, signal.SIGKILL)  # kill -9 the build and its worker processes at once
    p.wait()


@pytest.mark.slow
def test_kill9_and_resume_is_byte_identical(cache_env, tmp_path):
    seed = random.randrange(1 << 30)
    rnd = random.Random(seed)
    d = str(tmp_path / "killed")
    slow = {"DRIVEDPO_FAKE_SCORER_DELAY_S": "0.3"}  # 10 scenes: ~1.5 s with 2 workers
    # 1) two workers; killed at a random point after the first shard is recorded
    p = _cli(d, cache_env, 2, slow)
    t0 = time.time()
    while _index_shards(d) < 1 and p.poll() is None and time.time() - t0 < 30:
        time.sleep(0.01)
    time.sleep(rnd.uniform(0.0, 0.3))
    assert p.poll() is None, f"build finished before it could be killed (seed {seed})"
    _kill_group(p)
    n1 = _index_shards(d)
    assert n1 >= 1, (n1, seed)
    # 2) resumed in-process (1 worker), killed again at a random time, possibly during start-up
    p = _cli(d, cache_env, 1, slow)
    time.sleep(rnd.uniform(0.1, 0.9))
    _kill_group(p)
    # 3) resumed to the end
    p = _cli(d, cache_env, 2, {})
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err.decode()
    assert "resumed" in out.decode()
    assert "scene/s" in err.decode() or "s/scene" in err.decode()  # tqdm progress with rate
    assert_same_dir(cache_env["ref"], d)
    assert verify_cache(d, scenes_dir=cache_env["scenes"]) == []


def test_scene_token_mismatch_is_a_failure(cache_env, tmp_path):
    sc = str(tmp_path / "sc")
    shutil.copytree(cache_env["scenes"], sc)
    f = sorted(os.path.join(r, x) for r, _, fs in os.walk(sc) for x in fs if x.endswith(".scene.npz"))[0]
    os.rename(f, os.path.join(os.path.dirname(f), "renamedtoken.scene.npz"))
    r = build_cache(str(tmp_path / "c"), cache_env["a40"], scenes_dir=sc, score_fn=FAKE, progress=False)
    assert list(r.failed) == ["renamedtoken"] and "file name says token" in r.failed["renamedtoken"]


def test_navsim_source_needs_adapter(cache_env, tmp_path, hide_navsim):
    with pytest.raises(CacheError, match="NAVSIM v1.1 and nuPlan to be importable"):
        build_cache(
            str(tmp_path / "n"), cache_env["a40"], navsim_metric_cache=str(tmp_path), score_fn=FAKE, progress=False
        )


def test_navsim_source_through_adapter(cache_env, tmp_path, monkeypatch):
    from navsim_drivedpo.scenes.io import list_scene_files, load_scene

    files = list_scene_files(cache_env["scenes"])
    mod = types.ModuleType("navsim_drivedpo.integrations.navsim_adapter")
    mod.open_metric_cache_dir = lambda d: {
        os.path.basename(f)[:-10]: (lambda f=f: load_scene(f, with_sensors=False).metric) for f in files
    }
    pkg = types.ModuleType("navsim_drivedpo.integrations")
    pkg.__path__ = []
    monkeypatch.setitem(sys.modules, "navsim_drivedpo.integrations", pkg)
    monkeypatch.setitem(sys.modules, "navsim_drivedpo.integrations.navsim_adapter", mod)
    d = str(tmp_path / "n")
    r = build_cache(d, cache_env["a40"], navsim_metric_cache=str(tmp_path), score_fn=FAKE, shard_size=3, progress=False)
    assert r.ok and json.load(open(os.path.join(d, "header.json")))["source"]["kind"] == "navsim-metric-cache"
    for name in os.listdir(os.path.join(d, "shards")):  # same scores as from the scene files
        assert (
            open(os.path.join(d, "shards", name), "rb").read()
            == open(os.path.join(cache_env["ref"], "shards", name), "rb").read()
        )


@pytest.mark.slow
def test_ray_build(cache_env, tmp_path, monkeypatch):
    """A local Ray instance started and stopped here: an in-process build on it, and a CLI build (another driver
    process) connecting with --ray ADDRESS. Both must equal the local build byte for byte."""
    ray = pytest.importorskip("ray", reason="ray (optional extra 'ray') is not installed")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    try:
        r = _build(str(tmp_path / "ray"), cache_env, ray=True)
        address = ray.get_runtime_context().gcs_address
        cmd = [
            sys.executable,
            "-m",
            "navsim_drivedpo.cli",
            "cache",
            "build",
            "--anchors",
            cache_env["a40"],
            "--scenes",
            cache_env["scenes"],
            "--out",
            str(tmp_path / "ray_cli"),
            "--shard-size",
            "3",
            "--scorer",
            FAKE,
            "--ray",
            address,
            "--quiet",
        ]
        p = subprocess.run(
            cmd, cwd=ROOT, capture_output=True, timeout=120, env=dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
        )
    finally:
        ray.shutdown()
    assert r.ok
    assert_same_dir(cache_env["ref"], str(tmp_path / "ray"))
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    assert_same_dir(cache_env["ref"], str(tmp_path / "ray_cli"))


def test_real_scorer_integration(tmp_path):
    try:
        from navsim_drivedpo.scoring import SCORER_VERSION, score_candidates  # noqa: F401
    except ImportError:
        pytest.skip("scorer not available yet")
    from navsim_drivedpo.scenes.io import list_scene_files, load_scene
    from navsim_drivedpo.synthetic.generator import generate_suite

    sc = str(tmp_path / "scenes")
    generate_suite(sc, 2, seed=11, progress=False)
    a = str(tmp_path / "a.npy")
    np.save(a, make_anchors(16, 8, seed=2))
    r = build_cache(str(tmp_path / "c"), a, scenes_dir=sc, progress=False)
    assert r.ok, r.failed
    assert r.scorer_version == str(SCORER_VERSION)
    c = PDMSCache(str(tmp_path / "c"))
    poses = load_anchors(a).poses
    for f in list_scene_files(sc):
        m = load_scene(f, with_sensors=False).metric
        res = score_candidates(m, poses, 0.5)
        got = c.get(m.token)
        for k in ("nc", "dac", "ddc", "ttc", "c"):
            np.testing.assert_array_equal(got[k], getattr(res, k))
        assert np.max(np.abs(got["ep"] - res.ep)) <= 0.5 / EP_SCALE + 1e-12
        assert np.max(np.abs(got["pdms"] - res.score)) <= 1e-3


def test_concurrent_writer_refused(copy_ref, cache_env):
    fcntl = pytest.importorskip("fcntl")
    d = copy_ref()
    with open(os.path.join(d, ".lock"), "a") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running build holds it
        with pytest.raises(CacheError, match="another build or import is writing this cache"):
            _build(d, cache_env)
    assert _build(d, cache_env).shards_built == 0  # lock released -> resumes normally
    assert_same_dir(cache_env["ref"], d)
