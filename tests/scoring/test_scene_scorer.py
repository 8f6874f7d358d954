"""The scorer as a library (scoring/scene_scorer.py, docs/scorer_api.md): one scene prepared once, any number of
batches, both metric sets, the same numbers as the scorer functions; the one scorer interface."""

from __future__ import annotations

import json
import os
import threading

import numpy as np
import pytest

from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring import score_candidates
from navsim_drivedpo.scoring.pdm_scorer import PDM_SCORER
from navsim_drivedpo.scoring.scene_scorer import SceneScorer, get_scorer, score_scenes
from navsim_drivedpo.scoring.scorer import Scorer, ScoreResult
from navsim_drivedpo.scoring.v2 import EPDM_SCORER, score_candidates_v2
from navsim_drivedpo.scoring.v2.reactive import REACTIVE_EPDM_SCORER

HERE = os.path.dirname(__file__)
V2_SCENES = os.path.join(HERE, "..", "fixtures", "navsim_v2", "scenes")
SCENE = os.path.join(V2_SCENES, "curved_narrow_road_dac.json")
FIELDS_V11 = ("nc", "dac", "ddc", "ep", "ttc", "c", "score", "progress_raw")
FIELDS_V2 = ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "score", "progress_raw")


def _candidates(n: int, poses: int, dt: float, seed: int) -> np.ndarray:
    """(n, poses, 3) forward trajectories with random speed and curvature (x ahead, y left, heading)."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, poses + 1) * dt
    v = rng.uniform(0.0, 14.0, (n, 1))
    yaw_rate = rng.uniform(-0.25, 0.25, (n, 1))
    h = yaw_rate * t
    x = np.cumsum(v * np.cos(h) * dt, axis=1)
    y = np.cumsum(v * np.sin(h) * dt, axis=1)
    return np.stack([x, y, h], axis=-1)


def _equal(a, b, fields) -> None:
    for k in fields:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_v11_batches_equal_the_scorer_function(backend):
    if backend == "numba":
        pytest.importorskip("numba")
    scene = load_scene_json(SCENE)
    s = SceneScorer(scene, "v1.1", backend=backend)
    ctx = s.context
    for n, poses, dt, seed in ((64, 40, 0.1, 0), (200, 8, 0.5, 1), (3, 40, 0.1, 2)):
        c = _candidates(n, poses, dt, seed)
        got = s.score(c, dt)
        _equal(got, score_candidates(scene, c, dt, backend=backend), FIELDS_V11)
        assert got.score.shape == (n,) and isinstance(got, ScoreResult)
    assert s.context is ctx and ctx.raster is not None  # the scene's context and raster, built once


def test_v2_batches_equal_the_scorer_function():
    scene = load_scene_json(SCENE)
    s = SceneScorer(scene, "v2")
    for n, poses, dt, seed in ((64, 40, 0.1, 3), (17, 8, 0.5, 4)):
        c = _candidates(n, poses, dt, seed)
        got = s.score(c, dt)
        _equal(got, score_candidates_v2(scene, c, dt), FIELDS_V2)
        np.testing.assert_array_equal(s.rewards(c, dt), got.score)
    assert s.metric_set == "v2" and s.version == EPDM_SCORER.version


def test_sources_agree_file_json_document_and_scene():
    doc = json.load(open(SCENE))
    c = _candidates(32, 40, 0.1, 5)
    want = SceneScorer(load_scene_json(SCENE)).score(c, 0.1)
    _equal(SceneScorer.from_file(SCENE).score(c, 0.1), want, FIELDS_V11)
    _equal(SceneScorer.from_json(doc).score(c, 0.1), want, FIELDS_V11)


def test_many_scenes_in_one_call_with_different_batch_sizes():
    files = sorted(os.path.join(V2_SCENES, f) for f in os.listdir(V2_SCENES) if f.endswith(".json"))[:3]
    scorers = [SceneScorer.from_file(f, "v1.1") for f in files]
    batches = [_candidates(n, 40, 0.1, i) for i, n in enumerate((5, 40, 11))]
    out = score_scenes(scorers, batches, 0.1)
    for s, c, r in zip(scorers, batches, out):
        _equal(r, score_candidates(s.scene, c, 0.1), FIELDS_V11)
    with pytest.raises(ValueError, match="2 batches for 3 scenes"):
        score_scenes(scorers, batches[:2], 0.1)


def test_threads_sharing_one_scene_scorer_get_the_sequential_results():
    s = SceneScorer.from_file(SCENE, "v1.1", warm=False)  # the raster is built by the threads, under a lock
    batches = [_candidates(150, 40, 0.1, 10 + i) for i in range(4)]
    want = [score_candidates(s.scene, c, 0.1).score for c in batches]
    got = [None] * len(batches)

    def work(i):
        got[i] = s.score(batches[i], 0.1).score

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(batches))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)


def test_one_scorer_interface():
    for scorer, ms in ((PDM_SCORER, "v1.1"), (EPDM_SCORER, "v2"), (REACTIVE_EPDM_SCORER, "v2")):
        assert isinstance(scorer, Scorer) and scorer.metric_set == ms and scorer.version
    assert get_scorer("v1.1") is PDM_SCORER and get_scorer("v2", "reactive") is REACTIVE_EPDM_SCORER
    with pytest.raises(ValueError, match="needs metric_set 'v2'"):
        get_scorer("v1.1", "reactive")
    with pytest.raises(ValueError, match="unknown option"):
        PDM_SCORER.score(load_scene_json(SCENE), _candidates(2, 40, 0.1, 0), 0.1, human_filter=False)
    with pytest.raises(ValueError, match="lane graph"):
        SceneScorer(load_scene_json(SCENE), "v2", traffic="reactive")


def test_bad_candidates_name_the_field():
    s = SceneScorer.from_file(SCENE)
    bad = _candidates(2, 40, 0.1, 0)
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match=r"candidates: non-finite value .* \(1, 3, 0\)"):
        s.score(bad, 0.1)
    with pytest.raises(ValueError, match="exceeds the 5 s observation"):
        s.score(_candidates(2, 60, 0.1, 0), 0.1)


def test_rewards_inside_a_torch_training_step():
    """The pattern of docs/scorer_api.md: sample anchors from a policy, score them on the scene, rewards as a
    tensor, a policy-gradient loss; the rewards are the scorer's numbers and the gradient reaches the logits."""
    torch = pytest.importorskip("torch")
    s = SceneScorer.from_file(SCENE, "v1.1")
    anchors = _candidates(128, 40, 0.1, 7)
    logits = torch.zeros(len(anchors), requires_grad=True)
    g = torch.Generator().manual_seed(0)
    idx = torch.multinomial(torch.softmax(logits, 0), 32, replacement=True, generator=g)
    rewards = torch.from_numpy(s.rewards(anchors[idx.numpy()], 0.1)).float()
    loss = -(torch.log_softmax(logits, 0)[idx] * (rewards - rewards.mean())).mean()
    loss.backward()
    np.testing.assert_array_equal(
        rewards.numpy(), score_candidates(s.scene, anchors[idx.numpy()], 0.1).score.astype(np.float32)
    )
    assert torch.isfinite(logits.grad).all()
    assert (rewards.std() == 0) or logits.grad.abs().sum() > 0


def test_score_calls_from_threads_run_one_at_a_time():
    """SceneScorer.score holds a process-wide lock: concurrent calls into the compiled kernels aborted the
    process (module docstring of scoring/scene_scorer.py), so no two calls overlap, across scorers too."""
    a = SceneScorer.from_file(SCENE, "v1.1")
    b = SceneScorer.from_file(SCENE, "v1.1")
    inside, most = [0], [0]
    guard = threading.Lock()

    class Counting:
        def __init__(self, inner):
            self.inner = inner

        def score(self, *args, **kw):
            with guard:
                inside[0] += 1
                most[0] = max(most[0], inside[0])
            try:
                return self.inner.score(*args, **kw)
            finally:
                with guard:
                    inside[0] -= 1

    a.scorer, b.scorer = Counting(a.scorer), Counting(b.scorer)
    batches = [_candidates(60, 40, 0.1, 20 + i) for i in range(6)]
    threads = [threading.Thread(target=(a, b)[i % 2].score, args=(batches[i], 0.1)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1
