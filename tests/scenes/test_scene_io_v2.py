"""The optional NAVSIM v2 block in *.scene.npz files, and the synthetic suite's v2 block."""

import dataclasses
import json

import numpy as np
import pytest

from navsim_drivedpo.common.errors import SceneFormatError
from navsim_drivedpo.scenes.io import SceneRecord, list_scene_files, load_scene, save_scene
from navsim_drivedpo.scenes.v2_block import V2Block
from navsim_drivedpo.synthetic.generator import generate_suite


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("v2suite"))
    generate_suite(d, 6, seed=4, progress=False)
    return d


def _rewrite_header(path, edit):
    with np.load(path, allow_pickle=False) as z:  # our own file
        arrays = {k: z[k] for k in z.files}
    header = json.loads(arrays["header"].tobytes().decode("utf-8"))
    edit(header)
    arrays["header"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


@pytest.mark.slow
def test_synthetic_scenes_carry_the_v2_block(suite):
    for f in list_scene_files(suite):
        rec = load_scene(f, with_sensors=False)
        v2 = rec.metric.v2
        assert isinstance(v2, V2Block) and not v2.synthetic and not v2.has_previous
        h = v2.ego_history
        assert h.shape == (4, 8)
        np.testing.assert_array_equal(np.diff(h[:, 0]), 500000)  # 2 Hz history frames
        assert h[-1, 0] == rec.metric.ego.time_us
        np.testing.assert_array_equal(h[-1, 1:4], rec.metric.ego.rear_axle)  # the current frame's pose
        np.testing.assert_array_equal(v2.human_trajectory, rec.metric.human_trajectory)
        assert np.all(h[:, 4:] == h[:, 4:].astype(np.float32))  # NAVSIM's float32 ego status


def test_npz_round_trip_and_old_files(suite, tmp_path):
    f = list_scene_files(suite)[0]
    rec = load_scene(f)
    out = str(tmp_path / "copy.scene.npz")
    save_scene(out, rec)
    back = load_scene(out).metric.v2
    np.testing.assert_array_equal(back.ego_history, rec.metric.v2.ego_history)
    np.testing.assert_array_equal(back.human_trajectory, rec.metric.v2.human_trajectory)
    # with a previous frame (EC)
    prev = np.tile(np.concatenate([rec.metric.ego.rear_axle, np.zeros(8)]), (41, 1))
    v2 = dataclasses.replace(rec.metric.v2, previous_time_us=rec.metric.ego.time_us - 500000, previous_states=prev)
    save_scene(out, SceneRecord(dataclasses.replace(rec.metric, v2=v2), rec.scene))
    back = load_scene(out).metric.v2
    assert back.has_previous and back.previous_time_us == v2.previous_time_us
    np.testing.assert_array_equal(back.previous_states, prev)
    # a file without the block (every file written before it existed) loads with v2 = None
    old = str(tmp_path / "old.scene.npz")
    save_scene(old, SceneRecord(dataclasses.replace(rec.metric, v2=None), rec.scene))
    with np.load(old) as z:
        assert "navsim_v2" not in json.loads(z["header"].tobytes().decode())["metric"]
    assert load_scene(old).metric.v2 is None


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda b: b["ego_history"]["states"][1].__setitem__(0, 1.5), "navsim_v2.ego_history.states"),
        # only the current frame (a single past state is a history: the current frame is appended, scenes/v2_block.py)
        (lambda b: b["ego_history"].__setitem__("states", [b["ego_history"]["states"][-1]]), "ego_history.states"),
        (lambda b: b.__setitem__("scene_type", "weird"), "navsim_v2.scene_type"),
        (lambda b: b["human_trajectory"].__setitem__("poses", [[0.0, 0.0, 0.0]] * 7), "human_trajectory.poses"),
        (lambda b: b.__setitem__("previous_frame", {"time_us": 1, "simulated_states": []}), "previous_frame"),
    ],
)
def test_corrupt_v2_block_refused_naming_file_and_field(suite, tmp_path, edit, field):
    f = list_scene_files(suite)[1]
    out = str(tmp_path / "bad.scene.npz")
    save_scene(out, load_scene(f))
    _rewrite_header(out, lambda h: edit(h["metric"]["navsim_v2"]))
    with pytest.raises(SceneFormatError) as e:
        load_scene(out)
    assert out in str(e.value) and field in str(e.value)
