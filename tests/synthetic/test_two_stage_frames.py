"""navhard-style two-stage frames of the synthetic suite (``scenes generate --two-stage K``, synthetic/two_stage.py)."""

import filecmp
import io
import json
import os
import zipfile

import numpy as np
import pytest
import yaml

from navsim_drivedpo.evaluation.common import select_scenes
from navsim_drivedpo.scenes.io import TWO_STAGE_DIR, TWO_STAGE_MAPPING_NAME, list_scene_files, load_scene
from navsim_drivedpo.synthetic.families import FAMILIES
from navsim_drivedpo.synthetic.generator import generate_suite
from navsim_drivedpo.synthetic.two_stage import generate_two_stage
from navsim_drivedpo.synthetic.world import DEFAULT_GRID, extended_grid

FAMS = ["lead_braking", "intersection", "multilane_lane_change"]
OLD_KEYS = ["token", "family", "split", "index", "file", "bytes", "objects"]


@pytest.fixture(scope="module")
def suites(tmp_path_factory):
    root = tmp_path_factory.mktemp("suites")
    plain, ts = str(root / "plain"), str(root / "ts")
    generate_suite(plain, 3, seed=7, families=FAMS, progress=False)
    generate_suite(ts, 3, seed=7, families=FAMS, progress=False, two_stage=2)
    return plain, ts


def _manifest(d):
    with open(os.path.join(d, "manifest.json")) as fh:
        return json.load(fh)


def _members(path):
    with zipfile.ZipFile(path) as zf:
        return {n[:-4]: zf.read(n) for n in zf.namelist()}


def _header(raw):
    return json.loads(np.load(io.BytesIO(raw)).tobytes().decode())


@pytest.mark.slow
def test_plain_suite_is_unchanged(suites):
    plain, _ = suites
    m = _manifest(plain)
    assert "two_stage" not in m and all(list(e) == OLD_KEYS for e in m["scenes"])
    assert not os.path.exists(os.path.join(plain, TWO_STAGE_DIR))
    assert not os.path.exists(os.path.join(plain, TWO_STAGE_MAPPING_NAME))
    for e in m["scenes"]:
        assert not any(k.startswith("lane_graph") for k in _members(os.path.join(plain, e["file"])))


def test_now_frames_are_the_plain_suites_plus_a_lane_graph(suites):
    plain, ts = suites
    originals = [e for e in _manifest(ts)["scenes"] if e["split"] != TWO_STAGE_DIR]
    assert [{k: e[k] for k in OLD_KEYS if k != "bytes"} for e in originals] == [
        {k: e[k] for k in OLD_KEYS if k != "bytes"} for e in _manifest(plain)["scenes"]
    ]
    for e in originals:
        assert (e["frame_type"], e["stage"], e["role"], e["time_s"]) == ("original", 1, "now", 0.0)
        a, b = _members(os.path.join(plain, e["file"])), _members(os.path.join(ts, e["file"]))
        assert set(b) - set(a) == {k for k in b if k.startswith("lane_graph_")} and set(a) <= set(b)
        assert all(a[k] == b[k] for k in a if k != "header")
        hb = _header(b["header"])
        assert hb.pop("lane_graph")["version"] == 1 and hb == _header(a["header"])


def test_mapping_file_has_navsims_shape(suites):
    _, ts = suites
    with open(os.path.join(ts, TWO_STAGE_MAPPING_NAME)) as fh:
        doc = yaml.safe_load(fh)
    items = doc["reactive_all_mapping"]
    m = _manifest(ts)
    by_token = {e["token"]: e for e in m["scenes"]}
    assert len(by_token) == len(m["scenes"]) == 3 * (1 + 1 + 2 * 2)  # unique tokens
    assert [it[0] for it in items] == [e["token"] for e in m["scenes"][:3]]
    for now, prev, pairs in items:
        assert isinstance(now, str) and isinstance(prev, str) and len(pairs) == 2
        assert by_token[prev]["role"] == "previous" and by_token[prev]["stage"] == 1
        for j, (a, b) in enumerate(pairs):
            assert len(a) == len(b) == 17
            ea, eb = by_token[a], by_token[b]
            assert (ea["role"], eb["role"], ea["stage"], ea["frame_type"]) == ("now", "previous", 2, "synthetic")
            assert ea["pair"] == eb["pair"] == j and ea["original_token"] == eb["original_token"] == now
            assert ea["perturbation"] == eb["perturbation"]
    from navsim_drivedpo.evaluation.two_stage_mapping import read_mapping

    mapping = read_mapping(os.path.join(ts, TWO_STAGE_MAPPING_NAME))
    assert len(mapping) == 3 and all(len(v) == 2 for v in mapping.values())


def test_splits_caches_and_training_see_only_the_originals(suites):
    from navsim_drivedpo.training.trainer import select_scene_files

    plain, ts = suites
    assert [os.path.relpath(p, ts) for p in list_scene_files(ts)] == [
        os.path.relpath(p, plain) for p in list_scene_files(plain)
    ]
    assert len(list_scene_files(ts, include_two_stage=True)) == 18
    for split in ("train", "val", "test"):
        assert [e.token for e in select_scenes(ts, split)] == [e.token for e in select_scenes(plain, split)]
        if select_scenes(plain, split):
            got = [os.path.relpath(f, ts) for f in select_scene_files(ts, split)]
            assert got == [os.path.relpath(f, plain) for f in select_scene_files(plain, split)]
    assert len(select_scenes(ts)) == 3  # a one-stage selection: the originals only
    assert len(select_scenes(ts, include_two_stage=True)) == 18  # the two-stage evaluation indexes every frame


def test_frames_are_one_world_at_the_right_times(suites):
    _, ts = suites
    m = _manifest(ts)
    by_token = {e["token"]: e for e in m["scenes"]}
    with open(os.path.join(ts, TWO_STAGE_MAPPING_NAME)) as fh:
        items = yaml.safe_load(fh)["reactive_all_mapping"]
    for now_t, prev_t, pairs in items:
        now = load_scene(os.path.join(ts, by_token[now_t]["file"]))
        prev = load_scene(os.path.join(ts, by_token[prev_t]["file"]))
        t0 = now.metric.ego.time_us
        # previous = the now scene's frame at -0.5 s of the same log
        assert prev.metric.ego.time_us == t0 - 500_000 and now.scene.frames[2].token == prev_t
        np.testing.assert_array_equal(prev.metric.ego.rear_axle, now.scene.frames[2].ego_status.ego_pose)
        assert [f.token for f in prev.scene.frames[1:]] == [f.token for f in now.scene.frames[:-1]]
        assert not prev.metric.v2.synthetic and prev.metric.v2.human_trajectory is not None
        assert prev.metric.log_name == now.metric.log_name and prev.lane_graph is not None
        assert all(f.lidar.lidar_pc is not None for f in prev.scene.frames[:4])
        for a, b in pairs:
            n2 = load_scene(os.path.join(ts, by_token[a]["file"]))
            p2 = load_scene(os.path.join(ts, by_token[b]["file"]))
            assert n2.metric.ego.time_us == t0 + 4_000_000 and p2.metric.ego.time_us == t0 + 3_500_000
            for r in (n2, p2):
                assert r.metric.v2.synthetic and r.metric.v2.human_trajectory is None and r.lane_graph is not None
                assert r.metric.reference_origin == "pdm_closed" and r.metric.v2.ego_history.shape == (4, 8)
                assert r.scene.frames[3].cameras.cam_f0.image is not None
            # previous2 is 0.5 s earlier on the same perturbed motion: its first future frame is now2's current
            assert p2.scene.frames[4].token == a and n2.scene.frames[2].token == b
            np.testing.assert_array_equal(p2.scene.frames[4].ego_status.ego_pose, n2.metric.ego.rear_axle)
            np.testing.assert_array_equal(n2.scene.frames[2].ego_status.ego_pose, p2.metric.ego.rear_axle)
            # the start state is the human's at +4.0 s (the now scene's frame 11) plus the perturbation
            human = now.scene.frames[11].ego_status.ego_pose
            pert = by_token[a]["perturbation"]
            c, s = np.cos(human[2]), np.sin(human[2])
            d = n2.metric.ego.rear_axle[:2] - human[:2]
            np.testing.assert_allclose(
                [c * d[0] + s * d[1], -s * d[0] + c * d[1]], [pert["longitudinal_m"], pert["lateral_m"]], atol=1e-6
            )
            dh = np.angle(np.exp(1j * (n2.metric.ego.rear_axle[2] - human[2])))
            assert abs(dh - pert["heading_rad"]) < 1e-9
            # the same world: the objects at +4.0 s are the now scene's at step 40
            for i, tok in enumerate(n2.metric.objects.tokens):
                j = now.metric.objects.tokens.index(tok)
                np.testing.assert_allclose(n2.metric.objects.poses[i, 0], now.metric.objects.poses[j, 40], atol=1e-6)


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.slow
def test_extended_grid_world_equals_the_suites_on_shared_steps(family):
    """generate_two_stage checks it (RuntimeError otherwise); every family, and perturbed starts are valid."""
    b = generate_two_stage(family, 11, 4, 3)
    assert len(b.pairs) == 3
    for a, _ in b.pairs:
        assert set(a.perturbation) == {"longitudinal_m", "lateral_m", "heading_rad"}
        assert abs(a.perturbation["lateral_m"]) <= 1.0 and abs(a.perturbation["heading_rad"]) <= 0.1
    g = extended_grid()
    assert g.n == 111 and g.t[g.i0] == 0.0
    lo = g.i0 - DEFAULT_GRID.i0
    np.testing.assert_array_equal(g.t[lo : lo + DEFAULT_GRID.n], DEFAULT_GRID.t)


@pytest.mark.slow
def test_resume_and_determinism(suites, tmp_path):
    _, ts = suites
    again = str(tmp_path / "again")
    generate_suite(again, 3, seed=7, families=FAMS, progress=False, two_stage=2)
    m = _manifest(ts)
    assert _manifest(again) == m
    for e in m["scenes"]:
        assert filecmp.cmp(os.path.join(ts, e["file"]), os.path.join(again, e["file"]), shallow=False)
    before = {e["file"]: os.stat(os.path.join(again, e["file"])).st_mtime_ns for e in m["scenes"]}
    generate_suite(again, 3, seed=7, families=FAMS, progress=False, two_stage=2)  # resumed: nothing rewritten
    assert _manifest(again) == m
    assert before == {e["file"]: os.stat(os.path.join(again, e["file"])).st_mtime_ns for e in m["scenes"]}
    with open(os.path.join(again, TWO_STAGE_MAPPING_NAME)) as f1, open(os.path.join(ts, TWO_STAGE_MAPPING_NAME)) as f2:
        assert f1.read() == f2.read()


@pytest.mark.slow
def test_cli_two_stage(tmp_path, capsys):
    from navsim_drivedpo.cli import main

    out = str(tmp_path / "s")
    assert main(["scenes", "generate", "--out", out, "--n", "1", "--two-stage", "1", "--quiet"]) == 0
    assert "two-stage: 1 previous frames and 1 second-stage pairs" in capsys.readouterr().out
    assert len(list_scene_files(out, include_two_stage=True)) == 4
    # regenerating without the option refuses the two-stage frames (another suite) unless --force
    assert main(["scenes", "generate", "--out", out, "--n", "1", "--quiet"]) == 2
    assert main(["scenes", "generate", "--out", out, "--n", "1", "--quiet", "--force"]) == 0
    assert not os.path.exists(os.path.join(out, TWO_STAGE_MAPPING_NAME))
    assert len(list_scene_files(out, include_two_stage=True)) == 1


def test_lane_change_frames_follow_the_new_lane():
    """After the human's lane change the later frames' centreline (PDM-Closed, EP, LK) and driving command are
    those of the lane the human drives in, as NAVSIM's PDM-Closed starts from the ego's lane."""
    b = generate_two_stage("multilane_lane_change", 2, 0, 1)
    now = b.now.metric
    side = 1.0 if now.extra["promises"]["direction"] == "left" else -1.0
    x0, y0, h = now.ego.rear_axle
    c, s = np.cos(h), np.sin(h)
    for f in b.pairs[0]:
        cl = f.record.metric.centerline[:, :2] - [x0, y0]
        lat = -s * cl[:, 0] + c * cl[:, 1]  # lateral offset in the now frame (the route path is its lane 0)
        lane_w = now.extra["promises"].get("lane_width")
        assert np.all(side * lat > 2.5) and np.ptp(lat) < 1e-6, (lane_w, lat.min(), lat.max())
        assert list(f.record.scene.frames[3].ego_status.driving_command) == [0, 1, 0, 0]
