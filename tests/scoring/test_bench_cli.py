"""The benchmark commands run (figures are printed, not asserted: speed is checked by `make bench`)."""

import os

import pytest

from navsim_drivedpo.anchors.vocabulary import shipped_vocabulary_path
from navsim_drivedpo.cli import main


@pytest.mark.slow
def test_bench_cache_runs(capsys):
    shipped = shipped_vocabulary_path()
    assert main(["bench", "cache", "--scenes", "2", "--anchors", shipped]) == 0
    out = capsys.readouterr().out
    assert "1 worker(s)" in out and "2 worker(s)" in out and "anchor-scenes/s" in out


def test_bench_api_runs(capsys):
    shipped = shipped_vocabulary_path()
    scenes = os.path.join(os.path.dirname(__file__), "..", "fixtures", "scenes_json")
    args = ["bench", "api", "--scenes-json", scenes, "--scenes", "1", "--repeat", "1"]
    assert main(args + ["--no-cold", "--anchors", shipped]) == 0
    out = capsys.readouterr().out
    assert "context" in out and "64 candidates <= 5 ms" in out and "v2" in out
