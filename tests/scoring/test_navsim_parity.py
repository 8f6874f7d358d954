"""Our scorer against golden fixtures produced by the real NAVSIM v1.1 ``pdm_score`` (dev/navsim_parity).

Discrete metrics must be equal on every candidate; EP and PDMS within 1e-6; raw progress and the
simulated states (where stored) match too. Where NAVSIM's own value follows the platform's rounding (an object on
the ego's axis: the "agent ahead" / "behind" dot product within ulps of +-1), the expectation is nuPlan's
expression on the running machine (tests/scoring/rounding_edges.py). Every fixture is checked with both
backends (numpy, and the compiled numba kernels when numba is installed).
"""

import glob
import hashlib
import os

import numpy as np
import pytest

from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring import score_candidates

from rounding_edges import check_against_navsim  # tests/scoring/rounding_edges.py

HERE = os.path.dirname(__file__)
FIX = os.path.join(HERE, "..", "fixtures")
EDGE = sorted(glob.glob(os.path.join(FIX, "navsim", "edge", "*.npz")))
VOCAB = sorted(glob.glob(os.path.join(FIX, "navsim", "vocab8192", "*.npz")))
DISCRETE = ("nc", "dac", "ddc", "ttc", "c")


@pytest.fixture(params=["numpy", "numba"])
def backend(request):
    if request.param == "numba":
        pytest.importorskip("numba")
    return request.param


TOLERANCES = {**{k: 0.0 for k in DISCRETE}, "ep": 1e-6, "score": 1e-6}


def _compare(run, fx, label, extra=()):
    """The scorer's metrics (``run()``) against NAVSIM's ``fx``: equal where NAVSIM's value does not hinge on the
    platform's rounding, equal to nuPlan's expression on the running machine where it does (rounding_edges.py).
    ``extra``: reference metrics ("ref_<k>", 1e-9) compared too. Returns the scorer's result."""
    tol = {**TOLERANCES, **{f"ref_{k}": 1e-9 for k in extra}}

    def values(res):
        out = {k: getattr(res, k) for k in TOLERANCES}
        out.update({f"ref_{k}": np.full(len(res.score), res.reference[k]) for k in extra})
        return out

    n = len(fx["score"])
    stored = {k: (fx[k] if k in TOLERANCES else np.full(n, float(fx[k]))) for k in tol}
    res = check_against_navsim(run, stored, tol, values, label).result
    if "progress_raw" in fx.files:
        np.testing.assert_allclose(res.progress_raw, fx["progress_raw"], atol=1e-6, rtol=0, err_msg=label)
    return res


@pytest.mark.parametrize("path", EDGE, ids=[os.path.basename(p)[:-4] for p in EDGE])
@pytest.mark.slow
def test_edge_case_scene_matches_navsim(path, backend):
    fx = np.load(path)
    name = os.path.basename(path)[:-4]
    scene = load_scene_json(os.path.join(FIX, "scenes_json", name + ".json"))
    run = lambda: score_candidates(scene, fx["candidates"], float(fx["interval"]), return_states=True, backend=backend)
    ref = [k for k in ("nc", "dac", "progress_raw") if f"ref_{k}" in fx.files]
    res = _compare(run, fx, name, ref)
    if "states" in fx.files:  # (n, 2, 41, 11): [reference, candidate] simulated states for the first candidates
        st = fx["states"]
        np.testing.assert_allclose(
            res.states[: len(st)], st[:, 1], atol=1e-9, rtol=0, err_msg=f"{name}: simulated states"
        )


def test_edge_fixtures_are_present():
    assert len(EDGE) >= 10, "the NAVSIM edge-case fixtures are missing from tests/fixtures/navsim/edge"


@pytest.mark.parametrize("path", VOCAB, ids=[os.path.basename(p)[:-4] for p in VOCAB])
@pytest.mark.slow
def test_full_vocabulary_matches_navsim(path, vocab_8192_path, backend):
    fx = np.load(path)
    vocab = np.load(vocab_8192_path)
    if "vocab_sha256" in fx.files:  # the fixture was made with exactly this vocabulary file
        with open(vocab_8192_path, "rb") as fh:
            file_sha = hashlib.sha256(fh.read()).hexdigest()
        assert str(fx["vocab_sha256"]) in (file_sha, hashlib.sha256(np.ascontiguousarray(vocab).tobytes()).hexdigest())
    name = os.path.basename(path)[:-4]
    scene = load_scene_json(os.path.join(FIX, "scenes_json", name + ".json"))
    decoded = {k: fx[k] for k in fx.files}
    for k in ("nc", "ddc"):
        if decoded[k].dtype == np.uint8:
            decoded[k] = decoded[k] / 2.0
    for k in ("dac", "ttc", "c"):
        decoded[k] = decoded[k].astype(np.float64)

    class F(dict):
        files = list(decoded)

    _compare(lambda: score_candidates(scene, vocab, 0.1, backend=backend, return_states=True), F(decoded), name)
