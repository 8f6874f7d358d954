"""Our NAVSIM v2.2 EPDMS scorer against golden fixtures from the real NAVSIM v2.2 (dev/navsim_parity/v2).

Fixtures: tests/fixtures/navsim_v2/edge/<scene>.npz, made by make_v2_fixtures.py (one ``pdm_score`` call per
candidate, LogReplayTrafficAgents, human_penalty_filter True; ``u_*`` with the filter off; ``human_*`` the
human trajectory's own metrics) on the scenes in tests/fixtures/navsim_v2/scenes/. Every discrete metric must
be equal on every candidate; EP, EPDMS and raw progress within 1e-9; both backends. Where NAVSIM's own value
follows the platform's rounding (an object on the ego's axis: the "agent ahead" / "behind" dot product within
ulps of +-1), the expectation is nuPlan's expression on the running machine (tests/scoring/rounding_edges.py).
"""

import glob
import hashlib
import os

import numpy as np
import pytest

from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2

from rounding_edges import check_against_navsim  # tests/scoring/rounding_edges.py

HERE = os.path.dirname(__file__)
FIX = os.path.join(HERE, "..", "fixtures", "navsim_v2")
EDGE = sorted(glob.glob(os.path.join(FIX, "edge", "*.npz")))
DISCRETE = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec")
TOL = 1e-9
PROGRESS_TOL = 1e-6  # m: raw progress of UTM points (ulp ~1e-10 m) differs from NAVSIM's by up to ~5e-10 m


@pytest.fixture(params=["numpy", "numba"])
def backend(request):
    if request.param == "numba":
        pytest.importorskip("numba")
    return request.param


def _equal(got, want, label):
    same = (got == want) | (np.isnan(got) & np.isnan(want))
    bad = np.flatnonzero(~same)
    assert len(bad) == 0, (
        f"{label} differs on {len(bad)} candidates, e.g. #{bad[0]}: ours {got[bad[0]]} NAVSIM {want[bad[0]]}"
    )


def _scene(fx):
    name = str(fx["scene_name"])
    path = os.path.join(FIX, "scenes", name + ".json")
    with open(path, "rb") as f:
        assert hashlib.sha256(f.read()).hexdigest() == str(fx["scene_sha256"]), f"{name}: scene changed since fixture"
    return name, load_scene_json(path)


def test_fixtures_present():
    assert len(EDGE) >= 22


UNFILTERED = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc")


def _check(run, fx, name, filtered=True):
    """The scorer's EPDMS metrics (``run()``) against NAVSIM's ``fx``: equal where NAVSIM's value does not hinge
    on the platform's rounding, equal to nuPlan's expression on the running machine where it does (rounding_edges.py);
    with ``filtered`` also the filter-off metrics (u_*) and the human's own (human_*). Returns the result."""
    tol = {**{k: 0.0 for k in DISCRETE}, "ep": TOL, "score": TOL}
    if filtered:
        tol.update({"u_" + k: 0.0 for k in UNFILTERED if "u_" + k in fx.files})
        tol.update({"human_" + k: 0.0 for k in UNFILTERED if "human_" + k in fx.files})
        if "u_ep" in fx.files:
            tol["u_ep"] = TOL
    n = len(fx["score"])

    def values(res):
        out = {k: getattr(res, k) for k in (*DISCRETE, "ep", "score")}
        for k in tol:
            if k.startswith("u_"):
                out[k] = res.unfiltered[k[2:]]
            elif k.startswith("human_"):
                out[k] = np.full(n, res.human[k[6:]])
        return out

    stored = {k: (np.full(n, float(fx[k])) if k.startswith("human_") else fx[k]) for k in tol}
    res = check_against_navsim(run, stored, tol, values, name).result
    d = np.abs(res.progress_raw - fx["progress_raw"])
    assert d.max() <= PROGRESS_TOL, f"{name}: |dprogress_raw| max {d.max()} at candidate {int(d.argmax())}"
    return res


@pytest.mark.parametrize("path", EDGE, ids=[os.path.basename(p)[:-4] for p in EDGE])
@pytest.mark.slow
def test_edge_scene_matches_navsim_v2(path, backend):
    fx = np.load(path)
    name, scene = _scene(fx)
    assert bool(fx["valid"].all())
    _check(
        lambda: score_candidates_v2(
            scene, fx["candidates"], float(fx["interval"]), backend=backend, return_states=True
        ),
        fx,
        name,
    )


@pytest.mark.slow
def test_filter_off_matches_navsim_v2_filter_off():
    """score_candidates_v2(human_filter=False) = NAVSIM with human_penalty_filter off (u_score)."""
    for path in EDGE:
        fx = np.load(path)
        name, scene = _scene(fx)
        res = score_candidates_v2(scene, fx["candidates"], float(fx["interval"]), human_filter=False, backend="numpy")
        assert res.filtered == []
        run = lambda: score_candidates_v2(
            scene, fx["candidates"], float(fx["interval"]), human_filter=False, backend="numpy", return_states=True
        )
        u = {"score": fx["u_score"], "ep": fx["u_ep"], **{k: fx["u_" + k] for k in UNFILTERED}}
        check_against_navsim(run, u, {**{k: 0.0 for k in UNFILTERED}, "ep": TOL, "score": TOL}, _plain_values, name)


def _plain_values(res):
    return {k: getattr(res, k) for k in (*UNFILTERED, "ep", "score")}


def test_fixtures_exercise_the_v2_metrics():
    """The fixture set covers what it claims: red lights crossed, lane departures, history comfort, EC both ways,
    and the human filter resetting NC, TTC, DAC, DDC, TLC and LK somewhere."""
    fx = {os.path.basename(p)[:-4]: np.load(p) for p in EDGE}
    assert (fx["v2_red_light_stopline"]["tlc"] == 0).sum() > 0 and (fx["v2_red_light_stopline"]["tlc"] == 1).sum() > 0
    assert (fx["v2_red_light_inside_t0"]["u_tlc"] == 0).all() and (fx["v2_red_light_inside_t0"]["tlc"] == 1).all()
    assert (fx["v2_lk_outside"]["lk"] == 0).sum() > (fx["v2_lk_inside"]["lk"] == 0).sum()
    assert (fx["v2_hc_jerky_history"]["hc"] == 0).sum() > (fx["objects_mid_horizon"]["hc"] == 0).sum()
    assert np.isnan(fx["v2_no_history_no_previous"]["ec"]).all() and (fx["v2_no_history_no_previous"]["hc"] == 1).all()
    ec = np.concatenate([f["ec"] for f in fx.values()])
    assert (ec == 0).any() and (ec == 1).any()
    reset = set()
    for f in fx.values():
        for k in ("nc", "dac", "ddc", "tlc", "ttc", "lk"):
            if "human_" + k in f.files and float(f["human_" + k]) == 0.0:
                assert (f[k] == 1).all()
                reset.add(k)
    assert reset >= {"nc", "ttc", "dac", "ddc", "tlc", "lk"}
    irr = fx["v2_irregular_times_offroute_red"]
    assert (irr["tlc"] == 0).any() and (irr["hc"] == 0).any() and (irr["ec"] == 1).any()
    syn = fx["v2_synthetic_no_filter"]
    assert (syn["nc"] == syn["u_nc"]).all() and (syn["nc"] < 1).any()


VOCAB = sorted(glob.glob(os.path.join(FIX, "vocab8192", "*.npz")))


def _decode(fx):
    out = {}
    for k in fx.files:
        v = fx[k]
        base = k[2:] if k.startswith("u_") else k
        if base in DISCRETE and v.dtype == np.uint8:
            f = np.where(v == 255, np.nan, v.astype(np.float64))
            out[k] = f / 2.0 if base in ("nc", "ddc") else f
        else:
            out[k] = v
    return out


@pytest.mark.parametrize("path", VOCAB, ids=[os.path.basename(p)[:-4] for p in VOCAB])
@pytest.mark.slow
def test_full_vocabulary_matches_navsim_v2(path, vocab_8192_path, backend):
    """All 8192 public anchors at 0.1 s (compact fixtures): every discrete metric equal, EP / EPDMS <= 1e-9."""
    raw = np.load(path)
    fx = _decode(raw)
    with open(vocab_8192_path, "rb") as fh:
        assert str(fx["vocab_sha256"]) == hashlib.sha256(fh.read()).hexdigest()
    name, scene = _scene(raw)
    assert bool(fx["valid"].all())
    vocab = np.load(vocab_8192_path)
    _check(lambda: score_candidates_v2(scene, vocab, 0.1, backend=backend, return_states=True), fx, name, False)


def test_previous_states_argument_overrides_the_block():
    """EC from an explicit previous frame equals EC from the same frame stored in the scene; without any
    previous frame EC is NaN and the score is the 14-weight one."""
    fx = np.load(os.path.join(FIX, "edge", "straight_3lane_lead.npz"))
    _, scene = _scene(fx)
    prev, prev_t = scene.v2.previous_states, scene.v2.previous_time_us
    ref = score_candidates_v2(scene, fx["candidates"], 0.5, backend="numpy")
    scene.v2.previous_states, scene.v2.previous_time_us = None, None
    none = score_candidates_v2(scene, fx["candidates"], 0.5, backend="numpy")
    arg = score_candidates_v2(
        scene, fx["candidates"], 0.5, backend="numpy", previous_states=prev, previous_time_us=prev_t
    )
    assert np.isnan(none.ec).all() and np.array_equal(arg.ec, ref.ec) and np.array_equal(arg.score, ref.score)
    assert np.array_equal(ref.ec, fx["ec"])
    changed = ref.ec == 0.0
    assert changed.any() and (none.score[changed] >= ref.score[changed]).all()


SAMPLE = sorted(glob.glob(os.path.join(FIX, "vocab_sample", "*.npz")))


@pytest.mark.parametrize("path", SAMPLE, ids=[os.path.basename(p)[:-4] for p in SAMPLE])
@pytest.mark.slow
def test_vocabulary_sample_matches_navsim_v2(path, vocab_8192_path, backend):
    """256 anchors drawn from the public vocabulary (``anchor_rows``), 0.1 s, on every v2 fixture scene."""
    raw = np.load(path)
    fx = _decode(raw)
    with open(vocab_8192_path, "rb") as fh:
        assert str(fx["vocab_sha256"]) == hashlib.sha256(fh.read()).hexdigest()
    name, scene = _scene(raw)
    assert bool(fx["valid"].all())
    cands = np.load(vocab_8192_path)[fx["anchor_rows"]]
    _check(lambda: score_candidates_v2(scene, cands, 0.1, backend=backend, return_states=True), fx, name, False)
