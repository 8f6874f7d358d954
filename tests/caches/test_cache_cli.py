import argparse
import json
import os
import sys

import numpy as np
import pytest

from cachehelpers import FAKE, assert_same_dir
from navsim_drivedpo.cli import main
from navsim_drivedpo.cli.cache import register


def test_register_on_a_parser():
    p = argparse.ArgumentParser(prog="drivedpo")
    register(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(["cache", "build", "--anchors", "a.npy", "--out", "o", "--scenes", "s", "--workers", "3", "--ray"])
    assert a.workers == 3 and a.ray == "" and a.navsim_metric_cache is None and callable(a.func)
    a = p.parse_args(
        ["cache", "build", "--anchors", "a.npy", "--out", "o", "--navsim-metric-cache", "m", "--ray", "auto"]
    )
    assert a.ray == "auto" and a.scenes is None
    assert p.parse_args(["cache", "build", "--anchors", "a", "--out", "o", "--scenes", "s"]).ray is None
    with pytest.raises(SystemExit):
        p.parse_args(["cache", "build", "--anchors", "a", "--out", "o", "--scenes", "s", "--navsim-metric-cache", "m"])
    for cmd in (
        ["verify", "d", "--scenes", "s"],
        ["stats", "d", "--tau", "0.5", "--json"],
        ["export-gtrs", "d", "--out", "f.pkl"],
        ["import-gtrs", "f.pkl", "--anchors", "a.npy", "--out", "d"],
    ):
        assert callable(p.parse_args(["cache", *cmd]).func)


def test_cli_end_to_end(cache_env, tmp_path, capsys, hide_navsim):  # the --navsim-metric-cache refusal at the end
    d = str(tmp_path / "c")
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
    out = capsys.readouterr().out
    assert rc == 0 and "10 scenes x 48 anchors in 4 shards" in out and "anchor-scenes/s" in out
    assert_same_dir(cache_env["ref"], d)
    assert main(["cache", "verify", d, "--scenes", cache_env["scenes"], "--anchors", cache_env["a40"]]) == 0
    assert "OK" in capsys.readouterr().out
    assert main(["cache", "stats", d]) == 0
    out = capsys.readouterr().out
    assert "bytes per anchor per scene: 3.000 (shard data)" in out and "PDMS < tau=0.3" in out
    assert main(["cache", "stats", d, "--json", "--tau", "0.5"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["bytes_per_anchor_per_scene"] == 3.0 and s["scenes"] == 10 and s["tau"] == 0.5
    assert abs(sum(s["metrics"]["nc"].values()) - 1) < 1e-12 and 0 <= s["pdms_below_tau"] <= 1
    pkl = str(tmp_path / "s.pkl")
    assert main(["cache", "export-gtrs", d, "--out", pkl]) == 0
    d2 = str(tmp_path / "imp")
    assert main(["cache", "import-gtrs", pkl, "--anchors", cache_env["a40"], "--out", d2, "--shard-size", "3"]) == 0
    assert main(["cache", "verify", d2]) == 0
    capsys.readouterr()
    # problems -> exit 1 with a list; unusable input -> exit 2 with one error line
    os.unlink(os.path.join(d, "shards", "shard-00003.bin"))
    assert main(["cache", "verify", d, "--anchors", cache_env["a8"]]) == 1
    out = capsys.readouterr().out
    assert "shard-00003.bin: shard file missing" in out and "anchor vocabulary differs" in out
    assert main(["cache", "verify", str(tmp_path / "nothing")]) == 1
    bad = str(tmp_path / "bad.npy")
    np.save(bad, np.zeros((3, 5, 3)))
    assert (
        main(
            [
                "cache",
                "build",
                "--anchors",
                bad,
                "--scenes",
                cache_env["scenes"],
                "--out",
                str(tmp_path / "x"),
                "--scorer",
                FAKE,
                "--quiet",
            ]
        )
        == 2
    )
    assert "bad.npy" in capsys.readouterr().err
    assert (
        main(
            [
                "cache",
                "build",
                "--anchors",
                cache_env["a40"],
                "--navsim-metric-cache",
                str(tmp_path),
                "--out",
                str(tmp_path / "y"),
                "--scorer",
                FAKE,
            ]
        )
        == 2
    )
    assert "NAVSIM v1.1 and nuPlan" in capsys.readouterr().err


def test_bench(cache_env, capsys):
    from navsim_drivedpo.bench.caches import bench_build

    r = bench_build(cache_env["scenes"], cache_env["a40"], workers=1, score_fn=FAKE)
    assert r["scenes"] == 10 and r["anchor_scenes_per_s"] > 0 and r["failed"] == 0
    assert "anchor-scenes/s" in capsys.readouterr().out


def test_failures_are_listed_on_the_stderr_of_the_call(monkeypatch):
    """``cache build`` lists failed scenes on ``sys.stderr`` as it is when it runs. A stream bound when the module
    was imported (first CLI run of a process under a captured stderr, e.g. pytest's capsys) is closed by the time a
    later run reports failures: writing there failed with 'I/O operation on closed file'."""
    import importlib
    import io

    import navsim_drivedpo.cli.cache as cli_cache

    at_import = io.StringIO()
    monkeypatch.setattr(sys, "stderr", at_import)
    importlib.reload(cli_cache)  # imported under a captured stderr, as by the first CLI run of a test session
    at_import.close()  # the capture ends
    now = io.StringIO()
    monkeypatch.setattr(sys, "stderr", now)
    cli_cache._print_failures({"tok": "RuntimeError: boom"})
    assert "1 scene(s) failed" in now.getvalue() and "tok: RuntimeError: boom" in now.getvalue()
