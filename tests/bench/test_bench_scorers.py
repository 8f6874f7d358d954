"""The benchmarks take scorer objects and read their metric_set / version; bench api times NAVSIM v1.1 and v2.2."""

from __future__ import annotations

import pathlib
import shutil
import sys

import numpy as np
import pytest

from navsim_drivedpo.scoring.pdm_scorer import PDM_SCORER
from navsim_drivedpo.scoring.v2 import EPDM_SCORER

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCENE = ROOT / "tests" / "fixtures" / "navsim_v2" / "scenes" / "straight_3lane_lead.json"

#: a stand-in for dev/navsim_parity/navsim_timing.py: records its --version and reports fixed CPU times
FAKE_TIMING = """
import json, sys
args = sys.argv[1:]
version = args[args.index("--version") + 1]
open(sys.argv[0] + "." + version, "w").write(" ".join(args))
cpu = {"v1.1": 0.04, "v2": 0.09}[version]
print(json.dumps({"navsim_version": version, "per_candidate_s": 10 * cpu, "per_candidate_cpu_s": cpu}))
"""


class CountingScorer:
    def __init__(self, inner):
        self.inner, self.metric_set, self.version, self.calls = inner, inner.metric_set, "counting-1", 0

    def score(self, scene, candidates, interval_s, **kwargs):
        self.calls += 1
        return self.inner.score(scene, candidates, interval_s, **kwargs)

    def __repr__(self):
        return f"CountingScorer({self.metric_set})"


def _anchors():
    from navsim_drivedpo.anchors.vocabulary import default_vocabulary_path, load_vocabulary

    return np.asarray(load_vocabulary(default_vocabulary_path()), np.float64)


@pytest.mark.slow
def test_bench_api_times_navsim_v11_and_v22_against_their_own_rows(tmp_path, capsys):
    from navsim_drivedpo.bench.scorer_api import run_scorer_api_bench

    script = tmp_path / "timing.py"
    script.write_text(FAKE_TIMING)
    v11, v22 = tmp_path / "navsim11", tmp_path / "navsim22"
    rows = run_scorer_api_bench(
        [str(SCENE)],
        _anchors(),
        sizes=(8, 16),
        repeat=1,
        cold=False,
        navsim=str(v11),
        navsim_v2=str(v22),
        nuplan=str(tmp_path / "nuplan"),
        navsim_python=sys.executable,
        navsim_timing=str(script),
        navsim_sample=3,
    )
    out = capsys.readouterr().out
    by_set = {r["metric_set"]: r for r in rows}
    assert set(by_set) == {"v1.1", "v2"}
    assert by_set["v1.1"]["version"] == PDM_SCORER.version and by_set["v2"]["version"] == EPDM_SCORER.version
    for ms, cpu, checkout, label in (("v1.1", 0.04, v11, "NAVSIM v1.1"), ("v2", 0.09, v22, "NAVSIM v2.2")):
        r = by_set[ms]
        assert r["navsim_per_candidate_cpu_s"] == cpu
        assert r["navsim_ratio"] == pytest.approx(cpu / (r[16] / 16))
        assert f"{label} pdm_score on straight_3lane_lead (3 candidates one by one)" in out
        assert f"ours ({ms}, {r['version']})" in out
        args = (tmp_path / f"timing.py.{ms}").read_text().split()
        assert args[args.index("--navsim") + 1] == str(checkout) and args[args.index("--sample") + 1] == "3"


def test_bench_api_refuses_a_scorer_it_cannot_build():
    from navsim_drivedpo.bench.scorer_api import run_scorer_api_bench

    with pytest.raises(ValueError, match="is not the scorer SceneScorer builds for 'v2'"):
        run_scorer_api_bench(
            [str(SCENE)], _anchors(), scorers=(CountingScorer(EPDM_SCORER),), sizes=(4,), repeat=1, cold=False
        )


@pytest.mark.slow
def test_bench_epdms_scores_with_the_given_objects(tmp_path, capsys):
    from navsim_drivedpo.bench.epdms import bench_epdms

    shutil.copy(SCENE, tmp_path / SCENE.name)
    first, second = CountingScorer(PDM_SCORER), CountingScorer(EPDM_SCORER)
    out = bench_epdms(scenes_json=str(tmp_path), repeat=1, scorers=(first, second))
    assert first.calls == second.calls == 2  # warm-up + one timed call each
    assert out["rows"][0][0] == "straight_3lane_lead" and out["v1_1"] > 0 and out["v2"] > 0
    text = capsys.readouterr().out
    assert "v1.1 " in text and "v2 / v1.1" in text


def test_bench_score_wants_a_v11_scorer():
    from navsim_drivedpo.bench.scoring import run_scoring_bench

    with pytest.raises(ValueError, match="bench score times a NAVSIM v1.1 scorer"):
        run_scoring_bench(scorer=EPDM_SCORER)
