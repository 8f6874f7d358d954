"""What a converter naturally writes into the ``navsim_v2`` block (scenes/v2_block.py, docs/scene_json.md): an ego
history without the current frame, float64 ego velocity / acceleration, no ``scene_type``."""

import copy
import glob
import json
import os

import numpy as np
import pytest

from navsim_drivedpo.common.errors import SceneFormatError
from navsim_drivedpo.scenes.io import SceneRecord, load_scene, save_scene
from navsim_drivedpo.scenes.scene_json import scene_from_json_dict, scene_to_json_dict
from navsim_drivedpo.scenes.v2_block import CURRENT_FRAME_GAP_US
from navsim_drivedpo.scoring.v2 import score_candidates_v2

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2")
WITH_HISTORY = [
    p for p in sorted(glob.glob(os.path.join(FIX, "scenes", "*.json"))) if "no_history" not in os.path.basename(p)
]
FIELD = "navsim_v2.ego_history.states"


def _load(name_or_path):
    path = name_or_path if os.path.isabs(name_or_path) else os.path.join(FIX, "scenes", name_or_path + ".json")
    with open(path) as f:
        return json.load(f)


def _candidates(name):
    with np.load(os.path.join(FIX, "edge", name + ".npz")) as z:
        return z["candidates"], float(z["interval"])


@pytest.mark.parametrize("path", WITH_HISTORY, ids=[os.path.basename(p)[:-5] for p in WITH_HISTORY])
def test_history_without_the_current_frame_is_the_same_history(path):
    """Leaving out the current frame (the last state, at ego.time_us) gives the identical V2 block: the importer
    appends the current frame from ``ego``, as NAVSIM's past trajectory holds it."""
    d = _load(path)
    states = d["navsim_v2"]["ego_history"]["states"]
    assert states[-1][0] == d["ego"]["time_us"]  # the fixtures end with the current frame
    full = scene_from_json_dict(copy.deepcopy(d))
    d["navsim_v2"]["ego_history"]["states"] = states[:-1]
    past_only = scene_from_json_dict(d)
    np.testing.assert_array_equal(past_only.v2.ego_history, full.v2.ego_history)


def test_history_without_the_current_frame_scores_the_same():
    """HC depends on the history (the jerky-history fixture has HC 0 on some candidates): same EPDMS, every metric."""
    d = _load("v2_hc_jerky_history")
    cands, interval = _candidates("v2_hc_jerky_history")
    full = score_candidates_v2(scene_from_json_dict(copy.deepcopy(d)), cands, interval, backend="numpy")
    d["navsim_v2"]["ego_history"]["states"] = d["navsim_v2"]["ego_history"]["states"][:-1]
    past = score_candidates_v2(scene_from_json_dict(d), cands, interval, backend="numpy")
    assert 0.0 in full.hc and 1.0 in full.hc
    for k, v in full.as_dict().items():
        np.testing.assert_array_equal(getattr(past, k), v, err_msg=k)


def test_one_past_state_is_a_history():
    d = _load("straight_3lane_lead")
    now = d["ego"]["time_us"]
    d["navsim_v2"]["ego_history"]["states"] = d["navsim_v2"]["ego_history"]["states"][-2:-1]
    h = scene_from_json_dict(d).v2.ego_history
    assert h.shape == (2, 8) and h[-1, 0] == now and h[0, 0] == now - 500000


@pytest.mark.parametrize(
    "gap_us, reason", [(1, "ambiguous"), (CURRENT_FRAME_GAP_US - 1, "ambiguous"), (-1, "after the current frame")]
)
def test_ambiguous_or_future_end_is_refused(gap_us, reason):
    d = _load("straight_3lane_lead")
    d["navsim_v2"]["ego_history"]["states"][-1][0] = d["ego"]["time_us"] - gap_us
    with pytest.raises(SceneFormatError) as e:
        scene_from_json_dict(d, "conv.json")
    msg = str(e.value)
    assert "conv.json" in msg and FIELD in msg and reason in msg
    if reason == "ambiguous":
        assert f"time_us {d['ego']['time_us']} exactly" in msg  # says what to write


def test_a_past_frame_at_the_gap_is_accepted():
    d = _load("straight_3lane_lead")
    now = d["ego"]["time_us"]
    d["navsim_v2"]["ego_history"]["states"][-1][0] = now - CURRENT_FRAME_GAP_US
    h = scene_from_json_dict(d).v2.ego_history
    assert len(h) == 5 and h[-2, 0] == now - CURRENT_FRAME_GAP_US and h[-1, 0] == now


def test_only_the_current_frame_is_refused():
    d = _load("straight_3lane_lead")
    d["navsim_v2"]["ego_history"]["states"] = d["navsim_v2"]["ego_history"]["states"][-1:]
    with pytest.raises(SceneFormatError, match="only the current frame"):
        scene_from_json_dict(d)


# -- float64 ego velocity / acceleration ---------------------------------------------------------------------


def _with_odd_values(d):
    """Velocities / accelerations that float32 cannot hold (1.1, -0.3, ...), on the ego and on every history row."""
    d["ego"]["velocity"] = {"x": 4.1, "y": 0.1}
    d["ego"]["acceleration"] = {"x": -0.3, "y": 0.7}
    for r in d["navsim_v2"]["ego_history"]["states"]:
        r[4:8] = [4.1, 0.1, -0.3, 0.7]
    return d


def test_default_rounds_to_float32_as_navsim_logs():
    m = scene_from_json_dict(_with_odd_values(_load("straight_3lane_lead")))
    want = np.float32([4.1, 0.1]).astype(np.float64)
    np.testing.assert_array_equal(m.ego.velocity, want)
    np.testing.assert_array_equal(m.v2.ego_history[:, 4:6], np.tile(want, (4, 1)))
    assert m.v2.ego_status_dtype == "float32"
    assert "ego_status_dtype" not in scene_to_json_dict(m)["navsim_v2"]  # the default is not written


def test_float64_is_kept_on_the_ego_and_the_history_and_round_trips(tmp_path):
    d = _with_odd_values(_load("straight_3lane_lead"))
    d["navsim_v2"]["ego_status_dtype"] = "float64"
    d["navsim_v2"]["ego_history"]["states"] = d["navsim_v2"]["ego_history"]["states"][:-1]  # current from ego
    m = scene_from_json_dict(d)
    np.testing.assert_array_equal(m.ego.velocity, [4.1, 0.1])
    np.testing.assert_array_equal(m.ego.acceleration, [-0.3, 0.7])
    np.testing.assert_array_equal(m.v2.ego_history[:, 4:8], np.tile([4.1, 0.1, -0.3, 0.7], (4, 1)))
    again = scene_from_json_dict(json.loads(json.dumps(scene_to_json_dict(m))))
    np.testing.assert_array_equal(again.ego.velocity, m.ego.velocity)
    np.testing.assert_array_equal(again.v2.ego_history, m.v2.ego_history)
    out = str(tmp_path / "s.scene.npz")
    save_scene(out, SceneRecord(m, None))
    back = load_scene(out, with_sensors=False).metric
    assert back.v2.ego_status_dtype == "float64"
    np.testing.assert_array_equal(back.v2.ego_history, m.v2.ego_history)
    np.testing.assert_array_equal(back.ego.velocity, m.ego.velocity)


def test_float64_on_float32_values_scores_bit_identically():
    """Parity unchanged: on a fixture whose values float32 holds exactly, "float64" scores as the default."""
    d = _load("v2_red_light_stopline")
    cands, interval = _candidates("v2_red_light_stopline")
    base = score_candidates_v2(scene_from_json_dict(copy.deepcopy(d)), cands, interval, backend="numpy")
    d["navsim_v2"]["ego_status_dtype"] = "float64"
    kept = score_candidates_v2(scene_from_json_dict(d), cands, interval, backend="numpy")
    for k, v in base.as_dict().items():
        np.testing.assert_array_equal(getattr(kept, k), v, err_msg=k)


def test_float64_changes_the_values_where_float32_cannot_hold_them():
    """The option is real: on a fixture with non-float32 values (NAVSIM saw them rounded) it changes the scene."""
    d = _load("ep_ref_above_5m")
    base = scene_from_json_dict(copy.deepcopy(d))
    d["navsim_v2"]["ego_status_dtype"] = "float64"
    kept = scene_from_json_dict(d)
    assert not np.array_equal(base.v2.ego_history[:, 4:8], kept.v2.ego_history[:, 4:8])
    raw = np.array(d["navsim_v2"]["ego_history"]["states"], dtype=np.float64)[:, 4:8]
    np.testing.assert_array_equal(kept.v2.ego_history[:, 4:8], raw)


def test_bad_ego_status_dtype_is_refused():
    d = _load("straight_3lane_lead")
    d["navsim_v2"]["ego_status_dtype"] = "float16"
    with pytest.raises(SceneFormatError, match=r"navsim_v2\.ego_status_dtype.*'float16'"):
        scene_from_json_dict(d, "x.json")


# -- scene_type default --------------------------------------------------------------------------------------


def test_scene_type_defaults_from_the_human_trajectory():
    """NAVSIM's metric cache has a human trajectory exactly on original frames: no scene_type + a human trajectory
    = original (the human filter applies), no scene_type and none = synthetic (no filter)."""
    d = _load("v2_red_light_stopline")
    d["navsim_v2"].pop("scene_type")
    assert scene_from_json_dict(copy.deepcopy(d)).v2.synthetic is False
    d["navsim_v2"].pop("human_trajectory")
    v2 = scene_from_json_dict(copy.deepcopy(d)).v2
    assert v2.synthetic is True and v2.human_trajectory is None
    assert scene_to_json_dict(scene_from_json_dict(d))["navsim_v2"]["scene_type"] == "synthetic"  # written explicitly
