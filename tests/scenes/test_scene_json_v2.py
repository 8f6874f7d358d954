"""The optional ``navsim_v2`` block of pdm-scene/1 JSON (scenes/v2_block.py): old files load as before, the block
round-trips, bad blocks are rejected with the field named."""

import copy
import glob
import json
import os

import numpy as np
import pytest

from navsim_drivedpo.common.errors import SceneFormatError
from navsim_drivedpo.scenes.scene_json import load_scene_json, scene_from_json_dict, scene_to_json_dict

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures")
V1 = sorted(glob.glob(os.path.join(FIX, "scenes_json", "*.json")))
V2 = sorted(glob.glob(os.path.join(FIX, "navsim_v2", "scenes", "*.json")))


def _load(path):
    with open(path) as f:
        return json.load(f)


@pytest.mark.parametrize("path", V1[:4], ids=[os.path.basename(p) for p in V1[:4]])
def test_v1_files_have_no_block_and_export_unchanged(path):
    scene = load_scene_json(path)
    assert scene.v2 is None
    assert "navsim_v2" not in scene_to_json_dict(scene)


def test_v1_part_of_a_v2_scene_is_unchanged():
    """A v2 scene without its block loads to the same v1.1 metric scene (the block adds, never alters)."""
    d = _load(os.path.join(FIX, "navsim_v2", "scenes", "straight_3lane_lead.json"))
    with_block = scene_from_json_dict(copy.deepcopy(d))
    d.pop("navsim_v2")
    without = scene_from_json_dict(d)
    assert with_block.v2 is not None and without.v2 is None
    for f in ("token", "route_lane_ids", "red_light_lane_connectors"):
        assert getattr(with_block, f) == getattr(without, f)
    for f in ("centerline", "reference", "human_trajectory"):
        assert np.array_equal(getattr(with_block, f), getattr(without, f))
    assert np.array_equal(with_block.objects.poses, without.objects.poses)


@pytest.mark.parametrize("path", V2, ids=[os.path.basename(p) for p in V2])
def test_v2_block_round_trips(path):
    scene = load_scene_json(path)
    again = scene_from_json_dict(json.loads(json.dumps(scene_to_json_dict(scene))))
    a, b = scene.v2, again.v2
    assert a is not None and b is not None
    assert np.array_equal(a.ego_history, b.ego_history)
    assert a.synthetic == b.synthetic and a.previous_time_us == b.previous_time_us
    for f in ("human_trajectory", "previous_states"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None and y is None) or np.array_equal(x, y)


def _with(block_update):
    d = _load(os.path.join(FIX, "navsim_v2", "scenes", "straight_3lane_lead.json"))
    block_update(d["navsim_v2"])
    return d


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda b: b.update(version=2), "navsim_v2.version"),
        (lambda b: b.update(scene_type="real"), "navsim_v2.scene_type"),
        (lambda b: b["ego_history"].update(states=b["ego_history"]["states"][-1:]), "navsim_v2.ego_history.states"),
        (lambda b: b["ego_history"]["states"].reverse(), "navsim_v2.ego_history.states"),
        (
            lambda b: b["human_trajectory"].update(poses=b["human_trajectory"]["poses"][:7]),
            "navsim_v2.human_trajectory",
        ),
        (lambda b: b["human_trajectory"].update(interval_s=0.1), "navsim_v2.human_trajectory.interval_s"),
        (
            lambda b: b["previous_frame"].update(time_us=b["previous_frame"]["time_us"] - 600000),
            "navsim_v2.previous_frame",
        ),
        (lambda b: b["previous_frame"].update(simulated_states=[[0.0] * 11] * 40), "navsim_v2.previous_frame"),
    ],
)
def test_bad_v2_block_rejected(edit, field):
    with pytest.raises(SceneFormatError, match=field.replace(".", r"\.")):
        scene_from_json_dict(_with(edit), "x.json")


def test_history_velocities_are_float32():
    def edit(b):
        b["ego_history"]["states"][0][4] = 8.123456789

    scene = scene_from_json_dict(_with(edit))
    assert scene.v2.ego_history[0, 4] == float(np.float32(8.123456789))
