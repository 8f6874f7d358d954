"""Cache builds on a local Ray instance started and stopped by the test: a Ray worker killed mid-build (SIGKILL,
as a node failure) is retried and the cache still equals the local build byte for byte.

CI installs the ``ray`` extra and sets DRIVEDPO_REQUIRE_RAY=1, so there these tests fail instead of skipping
when Ray is missing."""

import os

import pytest

from cachehelpers import assert_same_dir
from navsim_drivedpo.caches import PDMSCache, build_cache
from fault_injection import KILL_MARKER_ENV, KILL_TOKEN_ENV, KILLER


def _ray():
    if os.environ.get("DRIVEDPO_REQUIRE_RAY") == "1":
        import ray  # CI: a missing extra is a failure

        return ray
    return pytest.importorskip("ray", reason="ray (optional extra 'ray') is not installed")


@pytest.mark.slow
def test_killed_ray_worker_is_retried_and_the_cache_is_identical(cache_env, tmp_path, monkeypatch):
    ray = _ray()
    victim = PDMSCache(cache_env["ref"]).tokens[5]  # a scene in the middle of the build
    marker = tmp_path / "killed.pid"
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    monkeypatch.setenv(KILL_TOKEN_ENV, victim)  # inherited by the raylet and its workers
    monkeypatch.setenv(KILL_MARKER_ENV, str(marker))
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    try:
        r = build_cache(
            str(tmp_path / "ray_killed"),
            cache_env["a40"],
            scenes_dir=cache_env["scenes"],
            score_fn=KILLER,
            shard_size=cache_env["shard_size"],
            progress=False,
            ray=True,
        )
    finally:
        ray.shutdown()
    assert marker.exists(), "the fault was not injected: no Ray worker scored the victim scene"
    assert int(marker.read_text()) != os.getpid()  # a worker process died, not this driver
    assert r.ok and not r.failed
    assert_same_dir(cache_env["ref"], str(tmp_path / "ray_killed"))
