"""NAVSIM v1.1 parity where an object is exactly on the ego's axis (tests/fixtures/navsim/collinear).

Four synthetic lead_braking scenes (lead vehicle in the ego's lane, ego heading along the lane) exported with
``drivedpo scenes export-json`` and scored by the real NAVSIM v1.1 ``pdm_score`` (dev/navsim_parity/
make_fixtures.py, 32 anchors of a k-means vocabulary at 0.1 s). There the "agent ahead" dot product of nuPlan's
``get_agent_relative_angle`` lies within an ulp of 1, so NAVSIM's own TTC follows the platform's rounding (a BLAS
ddot with fused or with plain multiply-adds): the stored values are one machine's, and the parity check decides
the candidates that hinge on that rounding with nuPlan's expression on the running machine
(tests/scoring/rounding_edges.py). The tests below also simulate other platforms: the check passes when NAVSIM
and the scorer round alike, and fails when only one of them rounds the other way or the scorer uses a plain
formula of its own.
"""

import glob
import os

import numpy as np
import pytest

import navsim_drivedpo.scoring.collisions as col
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring import score_candidates

from rounding_edges import FUSED, PLAIN, check_against_navsim, scorer_on

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim", "collinear")
NPZ = sorted(glob.glob(os.path.join(FIX, "*.npz")))
TOLERANCES = {"nc": 0.0, "dac": 0.0, "ddc": 0.0, "ttc": 0.0, "c": 0.0, "ep": 1e-9, "score": 1e-9}


def _values(res):
    return {k: getattr(res, k) for k in TOLERANCES}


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


def _score(path, backend="numpy"):
    fx, scene = _load(path)
    return score_candidates(scene, fx["candidates"], float(fx["interval"]), backend=backend, return_states=True)


def _check(path, backend="numpy", **kw):
    stored, name = {k: np.load(path)[k] for k in TOLERANCES}, os.path.basename(path)
    return check_against_navsim(lambda: _score(path, backend), stored, TOLERANCES, _values, name, **kw)


@pytest.mark.parametrize("path", NPZ, ids=[os.path.basename(p)[:-4] for p in NPZ])
@pytest.mark.slow
def test_collinear_lead_matches_navsim(path, backend):
    """Equal to NAVSIM v1.1 on the running machine: stored values where they do not hinge on rounding, nuPlan's
    expression evaluated here where they do."""
    _check(path, backend)


@pytest.mark.slow
def test_the_fixtures_exercise_the_edge():
    """Many candidates hinge on the rounding of the "ahead" dot product: the fixtures test the edge."""
    assert len(NPZ) == 4
    hinge = sum(len(_check(p).hinge) for p in NPZ)
    assert hinge >= 16


@pytest.mark.parametrize("platform", [FUSED, PLAIN], ids=["fused", "plain"])
@pytest.mark.slow
def test_simulated_platform_where_navsim_and_scorer_round_alike(monkeypatch, platform):
    """On a platform whose ddot fuses its multiply-adds (as the fixtures' machine did) or does not, NAVSIM and the
    scorer (both through numpy's np.dot / np.linalg.norm) round alike: the check passes on both, and the two
    platforms give different TTC on some candidates, so the check really follows the platform."""
    scorer_on(monkeypatch, platform)
    for p in NPZ:
        _check(p, arith=platform)
    ttc = {}
    for arith in (FUSED, PLAIN):
        scorer_on(monkeypatch, arith)
        ttc[arith.name] = np.concatenate([_score(p).ttc for p in NPZ])
    assert np.sum(ttc[FUSED.name] != ttc[PLAIN.name]) >= 8


@pytest.mark.parametrize("scorer,navsim", [(FUSED, PLAIN), (PLAIN, FUSED)], ids=["scorer-fused", "scorer-plain"])
def test_simulated_platform_where_only_the_scorer_rounds_the_other_way_fails(monkeypatch, scorer, navsim):
    """If the scorer rounded the edge one way and NAVSIM on the same machine the other, the check fails."""
    scorer_on(monkeypatch, scorer)
    with pytest.raises(AssertionError, match="differs from nuPlan's expression"):
        for p in NPZ:
            _check(p, arith=navsim)


def test_a_plain_formula_of_our_own_fails(monkeypatch):
    """The plain cos h * ux + sin h * uy (with its own normalisation) instead of nuPlan's expression: where NAVSIM's
    ddot fuses its multiply-adds (the fixtures' machine), the check fails."""
    monkeypatch.setattr(col, "_relative_angle", _plain_angle)
    with pytest.raises(AssertionError, match="differs from nuPlan's expression"):
        for p in NPZ:
            _check(p, arith=FUSED)


def test_a_wrong_decision_at_the_edge_fails(monkeypatch):
    """A scorer that takes an undefined angle (NaN, dot product past 1) for "ahead" fails the check."""
    orig = col._relative_angle
    monkeypatch.setattr(col, "_relative_angle", lambda r, c: np.nan_to_num(orig(r, c), nan=0.0))
    with pytest.raises(AssertionError):
        for p in NPZ:
            _check(p)


@pytest.mark.slow
def test_a_changed_stored_value_fails():
    """A stored TTC flipped on a candidate that does not hinge on rounding is reported."""
    fx = np.load(NPZ[0])
    rep = _check(NPZ[0])
    c = next(i for i in range(len(fx["candidates"])) if i not in rep.hinge)
    stored = {k: np.array(fx[k], dtype=np.float64) for k in TOLERANCES}
    stored["ttc"][c] = 1.0 - stored["ttc"][c]
    with pytest.raises(AssertionError, match=f"ttc differs on candidates \\[{c}\\]"):
        check_against_navsim(lambda: _score(NPZ[0]), stored, TOLERANCES, _values, "mutated")
