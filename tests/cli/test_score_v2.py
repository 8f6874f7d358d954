"""``drivedpo score --metric-set v2 [--traffic reactive|non_reactive]``: the score file holds exactly what the Python
API (``score_candidates_v2`` / ``score_candidates_v2_reactive``) returns, every metric, on the red-light fixture."""

from __future__ import annotations

import copy
import json
import math
import os

import numpy as np
import pytest

from navsim_drivedpo.cli import main
from navsim_drivedpo.cli.score import V2_FILE_KEYS, V2_METRICS
from navsim_drivedpo.scenes.lane_graph import lane_graph_from_json_dict
from navsim_drivedpo.scenes.scene_json import load_scene_json
from navsim_drivedpo.scoring.v2 import score_candidates_v2
from navsim_drivedpo.scoring.v2.reactive import score_candidates_v2_reactive

FIX = os.path.join(os.path.dirname(__file__), "..", "fixtures", "navsim_v2")
NAME = "v2_red_light_stopline"  # TLC 0 on the candidates that cross the red on-route lane connector
SCENE = os.path.join(FIX, "scenes", NAME + ".json")


@pytest.fixture(scope="module")
def cands(tmp_path_factory):
    with np.load(os.path.join(FIX, "edge", NAME + ".npz")) as z:
        arr, interval = z["candidates"], float(z["interval"])
    path = str(tmp_path_factory.mktemp("cands") / "cands.npy")
    np.save(path, arr)
    return path, arr, interval


def _score(scene, cands_path, interval, out, *extra):
    return main(
        ["score", "--scene", scene, "--candidates", cands_path, "--interval", str(interval), "--out", out, *extra]
    )


def _assert_file_is(out, res, traffic, human_filter=True):
    with np.load(out) as z:
        for k in V2_FILE_KEYS:
            np.testing.assert_array_equal(z[k], getattr(res, k), err_msg=k)
        for k, v in res.unfiltered.items():
            np.testing.assert_array_equal(z[f"unfiltered_{k}"], v, err_msg=f"unfiltered_{k}")
        for k, v in res.human.items():
            assert float(z[f"human_{k}"]) == v or (math.isnan(v) and math.isnan(float(z[f"human_{k}"]))), k
        for k, v in res.reference.items():
            np.testing.assert_array_equal(z[f"reference_{k}"], v, err_msg=f"reference_{k}")
        assert list(z["filtered"]) == list(res.filtered)
        assert str(z["metric_set"]) == "v2" and str(z["traffic"]) == traffic
        assert bool(z["human_filter"]) is human_filter
        assert set(V2_METRICS) <= set(z.files)


def test_v2_non_reactive_file_equals_the_python_api(cands, tmp_path, capsys):
    path, arr, interval = cands
    out = str(tmp_path / "v2.npz")
    assert _score(SCENE, path, interval, out, "--metric-set", "v2") == 0
    res = score_candidates_v2(load_scene_json(SCENE), arr, interval)
    _assert_file_is(out, res, "non_reactive")
    assert 0.0 in res.tlc and 1.0 in res.tlc  # the red light decides some candidates
    printed = capsys.readouterr().out
    for name in ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC", "EPDMS"):
        assert f" {name}" in printed
    assert f"{float(res.score.mean()):6.4f}" in printed and f"{float(res.tlc.mean()):6.4f}" in printed
    assert "log replay" in printed and "human-agent filter on" in printed
    # --traffic non_reactive is the default
    out2 = str(tmp_path / "v2b.npz")
    assert _score(SCENE, path, interval, out2, "--metric-set", "v2", "--traffic", "non_reactive") == 0
    _assert_file_is(out2, res, "non_reactive")


def _baseline(ring: np.ndarray, heading: float, points: int = 0) -> list:
    """The centre line of a 4-point lane rectangle (midpoints of its short edges), driven along ``heading``."""
    edges = [(ring[i], ring[(i + 1) % 4]) for i in range(4)]
    short = int(np.argmin([np.hypot(*(b - a)) for a, b in edges]))
    m1, m2 = (sum(edges[short]) / 2.0), (sum(edges[(short + 2) % 4]) / 2.0)
    h = math.atan2(m2[1] - m1[1], m2[0] - m1[0])
    if abs(math.atan2(math.sin(heading - h), math.cos(heading - h))) > math.pi / 2:
        m1, m2 = m2, m1
    # 1 m apart unless ``points`` is given: the IDM path drops the baseline's last point (nuPlan)
    n = points or int(math.ceil(float(np.hypot(*(m2 - m1))))) + 1
    return [list(m1 + s * (m2 - m1)) for s in np.linspace(0.0, 1.0, n)]


#: the red-light scene's four through routes (in lane, connector, out lane) and their heading [rad]: south to north
#: is the ego's (-1.2), the crossing road is 0.37 (the crossing vehicles' headings)
ROUTES = {
    ("lane_s_in", "lc_s_n", "lane_n_out"): -1.2,
    ("lane_n_in", "lc_n_s", "lane_s_out"): -1.2 + math.pi,
    ("lane_w_in", "lc_w_e", "lane_e_out"): 0.37,
    ("lane_e_in", "lc_e_w", "lane_w_out"): 0.37 - math.pi,
}


def _with_lane_graph(d: dict, points: int = 0) -> dict:
    """The scene with a ``lane_graph`` block: every lane / lane connector, driven along its through route, so the
    reactive scorer has IDM agents (the three vehicles) to move."""
    d = copy.deepcopy(d)
    heading = {tok: h for route, h in ROUTES.items() for tok in route}
    lanes = []
    for p in d["map"]["polygons"]:
        if p["layer"] in ("LANE", "LANE_CONNECTOR"):
            ring = np.asarray(p["exterior"], np.float64)
            lanes.append(
                {"token": p["token"], "baseline": _baseline(ring, heading[p["token"]], points), "speed_limit_mps": None}
            )
    d["lane_graph"] = {"lanes": lanes}
    return d


def test_v2_reactive_file_equals_the_python_api(cands, tmp_path, capsys):
    path, arr, interval = cands
    with open(SCENE) as f:
        d = _with_lane_graph(json.load(f))
    scene_path = str(tmp_path / "red_light_lanes.json")
    with open(scene_path, "w") as f:
        json.dump(d, f)
    out = str(tmp_path / "reactive.npz")
    assert _score(scene_path, path, interval, out, "--metric-set", "v2", "--traffic", "reactive") == 0
    graph = lane_graph_from_json_dict(d)
    assert graph is not None and len(graph) >= 3
    res = score_candidates_v2_reactive(load_scene_json(scene_path), arr, interval, graph)
    _assert_file_is(out, res, "reactive")
    assert np.asarray(res.reference["nc"]).shape == (len(arr),)  # the reference is scored in each candidate's world
    assert "reactive IDM traffic" in capsys.readouterr().out


def test_reactive_without_a_lane_graph_is_a_usage_error(cands, tmp_path, capsys):
    path, _, interval = cands
    assert _score(SCENE, path, interval, str(tmp_path / "o.npz"), "--metric-set", "v2", "--traffic", "reactive") == 2
    err = capsys.readouterr().err
    assert err.startswith("drivedpo: error:") and SCENE in err and "lane graph" in err and "Traceback" not in err
    assert not (tmp_path / "o.npz").exists()


def test_reactive_world_failure_is_one_line_naming_the_scene(cands, tmp_path, capsys):
    """8-point baselines: the IDM path (the baseline minus its last point) ends 15 m before the lane does, behind
    the vehicle waiting at the stop line; NAVSIM's IDM agent raises there, the command says so in one line."""
    path, _, interval = cands
    with open(SCENE) as f:
        d = _with_lane_graph(json.load(f), points=8)
    scene_path = str(tmp_path / "short_baselines.json")
    with open(scene_path, "w") as f:
        json.dump(d, f)
    out = str(tmp_path / "o.npz")
    assert _score(scene_path, path, interval, out, "--metric-set", "v2", "--traffic", "reactive") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and scene_path in err and "lane_graph baselines" in err and "Traceback" not in err
    assert not os.path.exists(out)


def test_v2_options_need_metric_set_v2(cands, tmp_path, capsys):
    path, _, interval = cands
    for extra in (["--traffic", "reactive"], ["--no-human-filter"]):
        assert _score(SCENE, path, interval, str(tmp_path / "o.npz"), *extra) == 2
        assert "only with --metric-set v2" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        _score(SCENE, path, interval, str(tmp_path / "o.npz"), "--metric-set", "v3")
    assert e.value.code == 2


def test_original_frame_without_human_trajectory_says_what_to_add(cands, tmp_path, capsys):
    path, arr, interval = cands
    with open(SCENE) as f:
        d = json.load(f)
    assert d["navsim_v2"]["scene_type"] == "original"
    d["navsim_v2"].pop("human_trajectory")
    scene_path = str(tmp_path / "no_human.json")
    with open(scene_path, "w") as f:
        json.dump(d, f)
    out = str(tmp_path / "o.npz")
    assert _score(scene_path, path, interval, out, "--metric-set", "v2") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and scene_path in err and "navsim_v2.human_trajectory" in err
    assert '"human_trajectory": {"interval_s": 0.5, "poses"' in err and '"scene_type": "synthetic"' in err
    assert not os.path.exists(out)
    # scored without the filter when asked, as the API with human_filter=False
    assert _score(scene_path, path, interval, out, "--metric-set", "v2", "--no-human-filter") == 0
    res = score_candidates_v2(load_scene_json(scene_path), arr, interval, human_filter=False)
    _assert_file_is(out, res, "non_reactive", human_filter=False)
    assert "off (--no-human-filter)" in capsys.readouterr().out


def test_bad_candidates_and_existing_output(cands, tmp_path, capsys):
    path, arr, interval = cands
    bad = str(tmp_path / "bad.npy")
    np.save(bad, arr[:, :, :2])
    assert _score(SCENE, bad, interval, str(tmp_path / "o.npz"), "--metric-set", "v2") == 2
    err = capsys.readouterr().err
    assert err.startswith(f"drivedpo: error: {bad}:") and "Traceback" not in err
    out = str(tmp_path / "exists.npz")
    with open(out, "w") as f:
        f.write("x")
    assert _score(SCENE, path, interval, out, "--metric-set", "v2") == 2
    assert "--force" in capsys.readouterr().err
    assert _score(SCENE, path, interval, out, "--metric-set", "v2", "--force") == 0
