"""NAVSIM v1.1 parity where an object is exactly on the ego's axis (tests/fixtures/navsim/collinear).

Four synthetic lead_braking scenes (lead vehicle in the ego's lane, ego heading along the lane) exported with
``drivedpo scenes export-json`` and scored by the real NAVSIM v1.1 ``pdm_score`` (tools/navsim_parity/
make_fixtures.py, 32 anchors of a k-means vocabulary at 0.1 s). There the "agent ahead" dot product of nuPlan's
``get_agent_relative_angle`` lies within an ulp of 1, and a plain ``cos h * ux + sin h * uy`` rounds to the other
side of it: the scorer had TTC wrong on 16 of these candidates before ``scoring/collisions._relative_angle`` let
nuPlan's own ``np.dot`` / ``np.linalg.norm`` decide at that edge.
"""

import glob
import os

import numpy as np
import pytest

import navsim_drivedpo.scoring.collisions as col
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring import score_candidates

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim", "collinear")
NPZ = sorted(glob.glob(os.path.join(FIX, "*.npz")))
DISCRETE = ("nc", "dac", "ddc", "ttc", "c")


def _plain_angle(rear, centroid):
    dx, dy = centroid[:, 0] - rear[:, 0], centroid[:, 1] - rear[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.sqrt(dx * dx + dy * dy)
        return np.arccos(np.cos(rear[:, 2]) * (dx / n) + np.sin(rear[:, 2]) * (dy / n))


@pytest.fixture(params=["numpy", "numba"])
def backend(request):
    if request.param == "numba":
        pytest.importorskip("numba")
    return request.param


def _load(path):
    fx = np.load(path)
    scene = load_scene_json(os.path.join(FIX, "scenes", os.path.basename(path)[:-4] + ".json"))
    return fx, scene


@pytest.mark.parametrize("path", NPZ, ids=[os.path.basename(p)[:-4] for p in NPZ])
def test_collinear_lead_matches_navsim(path, backend):
    fx, scene = _load(path)
    res = score_candidates(scene, fx["candidates"], float(fx["interval"]), backend=backend)
    for k in DISCRETE:
        bad = np.flatnonzero(getattr(res, k) != fx[k])
        assert len(bad) == 0, f"{k} differs on candidates {bad.tolist()}"
    for k in ("ep", "score"):
        assert np.max(np.abs(getattr(res, k) - fx[k])) <= 1e-9


def test_the_fixtures_exercise_the_edge(monkeypatch):
    """With the plain formula, TTC differs from NAVSIM on these scenes: the fixtures catch a regression."""
    monkeypatch.setattr(col, "_relative_angle", _plain_angle)
    wrong = 0
    for path in NPZ:
        fx, scene = _load(path)
        wrong += int(np.sum(score_candidates(scene, fx["candidates"], 0.1, backend="numpy").ttc != fx["ttc"]))
    assert len(NPZ) == 4 and wrong >= 8
