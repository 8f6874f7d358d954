"""Evaluation takes a scorer object (scoring.scorer.Scorer) and reads its metric_set and version."""

from __future__ import annotations

import os

import numpy as np
import pytest

from navsim_drivedpo.evaluation import ConstantVelocityAgent, evaluate_agent
from navsim_drivedpo.evaluation.common import resolve_scorer, traffic_of
from navsim_drivedpo.evaluation.evaluate import score_trajectory
from navsim_drivedpo.evaluation.evaluate_two_stage import two_stage_scorer
from navsim_drivedpo.scenes.io import load_scene
from navsim_drivedpo.scoring.pdm_scorer import PDM_SCORER
from navsim_drivedpo.scoring.v2 import EPDM_SCORER
from navsim_drivedpo.scoring.v2.reactive import REACTIVE_EPDM_SCORER


class CountingScorer:
    """A scorer object of another's metric set that counts its calls and reports its own version."""

    def __init__(self, inner, version="counting-1"):
        self.inner, self.metric_set, self.version, self.calls = inner, inner.metric_set, version, 0

    def prepare(self, scene, **options):
        return self.inner.prepare(scene, **options)

    def score(self, scene, candidates, interval_s, **kwargs):
        self.calls += 1
        return self.inner.score(scene, candidates, interval_s, **kwargs)

    __call__ = score

    def __repr__(self):
        return f"CountingScorer({self.metric_set})"


def test_resolve_scorer_names_objects_and_refusals():
    assert resolve_scorer() is PDM_SCORER and resolve_scorer(None, "v2") is EPDM_SCORER
    assert resolve_scorer("v2") is EPDM_SCORER and resolve_scorer(None, "v2", "reactive") is REACTIVE_EPDM_SCORER
    assert resolve_scorer(EPDM_SCORER, "v2") is EPDM_SCORER
    with pytest.raises(ValueError, match="scores metric set 'v2', not 'v1.1'"):
        resolve_scorer(EPDM_SCORER, "v1.1")
    with pytest.raises(TypeError, match="has no 'metric_set'"):
        resolve_scorer(object())
    assert traffic_of(REACTIVE_EPDM_SCORER) == "reactive" and traffic_of(EPDM_SCORER) == "non_reactive"
    assert two_stage_scorer() == (REACTIVE_EPDM_SCORER, "reactive")
    assert two_stage_scorer(None, "non_reactive") == (EPDM_SCORER, "non_reactive")
    assert two_stage_scorer(EPDM_SCORER) == (EPDM_SCORER, "non_reactive")
    with pytest.raises(ValueError, match="drives non_reactive traffic"):
        two_stage_scorer(EPDM_SCORER, "reactive")
    with pytest.raises(ValueError, match="not 'v2'"):
        two_stage_scorer(PDM_SCORER)
    with pytest.raises(ValueError, match="traffic: expected one of"):
        two_stage_scorer(None, "sometimes")


@pytest.mark.slow
@pytest.mark.parametrize("metric_set,inner", [("v1.1", PDM_SCORER), ("v2", EPDM_SCORER)])
def test_evaluate_agent_with_a_scorer_object_is_the_metric_set_run(eval_suite, tmp_path, metric_set, inner):
    """scorer=<object> writes the same files as metric_set=<its set>, scores through the object (once per scene)
    and records its version."""
    d, entries = eval_suite
    by_name = evaluate_agent(ConstantVelocityAgent(), d, str(tmp_path / "name"), metric_set=metric_set, verbose=False)
    counting = CountingScorer(inner)
    by_obj = evaluate_agent(ConstantVelocityAgent(), d, str(tmp_path / "obj"), scorer=counting, verbose=False)
    assert counting.calls == len(entries)
    for f in ("pdm_scores.csv", "failures.json"):
        assert (tmp_path / "name" / f).read_bytes() == (tmp_path / "obj" / f).read_bytes()
    assert by_name.attrs["scorer_version"] == inner.version and by_obj.attrs["scorer_version"] == "counting-1"
    assert by_obj.attrs["metric_set"] == metric_set


def test_score_trajectory_reads_the_objects_metric_set(eval_suite):
    d, entries = eval_suite
    rec = load_scene(os.path.join(d, entries[0]["file"]))
    traj = ConstantVelocityAgent().compute_trajectory(rec.scene.get_agent_input())
    v2 = score_trajectory(rec.metric, traj, CountingScorer(EPDM_SCORER))
    assert "lane_keeping" in v2 and "comfort" not in v2
    np.testing.assert_equal(v2, score_trajectory(rec.metric, traj, "v2"))  # EC NaN: no previous frame
    v1 = score_trajectory(rec.metric, traj)
    assert "comfort" in v1 and "lane_keeping" not in v1
