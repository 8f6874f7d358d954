"""A converter-style v2 scene against the REAL NAVSIM v2.2: a past-only ego history, float64 ego velocities /
accelerations (``ego_status_dtype``), no ``scene_type`` (tests/fixtures/navsim_v2/converter/, written by
dev/navsim_parity/v2/make_converter_scene.py; NAVSIM's numbers by make_v2_fixtures.py, whose JSON -> MetricCache
builder appends the current frame to a past-only history and keeps float64 values as NAVSIM keeps an ``EgoStatus``
stored in float64). Every discrete metric equal on every candidate, EP / EPDMS within 1e-9, as
tests/scoring/test_epdms_parity.py for the other v2 scenes."""

import hashlib
import json
import os

import numpy as np
import pytest

from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2", "converter")
NAME = "v2_converter_red_light"
DISCRETE = ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc", "ec")
TOL = 1e-9


@pytest.fixture(params=["numpy", "numba"])
def backend(request):
    if request.param == "numba":
        pytest.importorskip("numba")
    return request.param


@pytest.fixture(scope="module")
def fixture():
    path = os.path.join(FIX, NAME + ".json")
    with open(path, "rb") as f:
        raw = f.read()
    z = np.load(os.path.join(FIX, NAME + ".npz"))
    assert hashlib.sha256(raw).hexdigest() == str(z["scene_sha256"]), "scene changed since the fixture"
    return json.loads(raw), load_scene_json(path), z


def test_the_scene_is_what_a_converter_writes(fixture):
    d, scene, _ = fixture
    block = d["navsim_v2"]
    assert "scene_type" not in block and block["ego_status_dtype"] == "float64"
    assert block["ego_history"]["states"][-1][0] < d["ego"]["time_us"]  # past frames only
    h = scene.v2.ego_history
    assert len(h) == len(block["ego_history"]["states"]) + 1 and h[-1, 0] == scene.ego.time_us
    assert not scene.v2.synthetic  # original: it has a human trajectory
    assert np.any(h[:, 4:8] != h[:, 4:8].astype(np.float32))  # values float32 cannot hold, kept
    assert scene.ego.velocity[0] == 3.05


def _equal(got, want, label):
    same = (got == want) | (np.isnan(got) & np.isnan(want))
    bad = np.flatnonzero(~same)
    assert len(bad) == 0, (
        f"{label} differs on {len(bad)} candidates, e.g. #{bad[0]}: ours {got[bad[0]]} NAVSIM {want[bad[0]]}"
    )


def test_matches_navsim(fixture, backend):
    _, scene, z = fixture
    res = score_candidates_v2(scene, z["candidates"], float(z["interval"]), backend=backend)
    for k in DISCRETE:
        _equal(getattr(res, k), z[k], k)
    for k in ("ep", "score"):
        assert np.abs(getattr(res, k) - z[k]).max() <= TOL, k
    for k in ("nc", "dac", "ddc", "tlc", "ttc", "lk", "hc"):
        _equal(res.unfiltered[k], z["u_" + k], "u_" + k)
        assert res.human[k] == float(z["human_" + k]), "human_" + k
    assert 0.0 in res.hc and 1.0 in res.hc and 0.0 in res.tlc  # history comfort and the red light decide
    off = score_candidates_v2(scene, z["candidates"], float(z["interval"]), backend=backend, human_filter=False)
    for k in DISCRETE:
        _equal(getattr(off, k), z["u_" + k], "u_" + k)
    assert np.abs(off.score - z["u_score"]).max() <= TOL
