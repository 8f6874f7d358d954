"""The optional lane graph in *.scene.npz files and its pdm-scene/1 JSON import / export (scenes/io.py)."""

import json
import zipfile

import numpy as np
import pytest

from navsim_drivedpo.common.errors import SceneFormatError
from navsim_drivedpo.scenes.io import LANE_GRAPH_MEMBERS, SceneRecord, load_scene, save_scene
from navsim_drivedpo.scenes.lane_graph import LaneGraph
from navsim_drivedpo.synthetic.generator import generate_scene


def _graph(metric) -> LaneGraph:
    """A hand-made graph over the scene's LANE polygons (one of them without a speed limit, one far away)."""
    lanes = [i for i, layer in enumerate(metric.map.layers) if layer == "LANE"][:3]
    tokens = [metric.map.tokens[i] for i in lanes] + ["far_lane"]
    polys = [np.asarray(metric.map.exteriors[i]) for i in lanes] + [np.array([[0.0, 0], [10, 0], [10, 3], [0, 3]])]
    bases = [p[:3] + 0.25 for p in polys[:-1]] + [np.array([[0.0, 1.5], [5, 1.5], [10, 1.5]])]
    speeds = np.array([13.4] + [np.nan] * (len(tokens) - 2) + [8.0])
    inters = [np.array([[1.0, 1], [2, 1], [2, 2], [1, 2]])]
    return LaneGraph(tokens, ["LANE"] * len(tokens), polys, bases, speeds, inters)


@pytest.fixture(scope="module")
def record():
    r = generate_scene("lead_braking", 0, 1)
    return SceneRecord(r.metric, r.scene, _graph(r.metric))


def _same_graph(a: LaneGraph, b: LaneGraph) -> None:
    assert a.tokens == b.tokens and a.layers == b.layers
    for x, y in zip(a.polygons + a.baselines + a.intersections, b.polygons + b.baselines + b.intersections):
        np.testing.assert_array_equal(x, y)
    assert len(a.intersections) == len(b.intersections)
    np.testing.assert_array_equal(a.speed_limits, b.speed_limits)  # NaN == NaN here


def test_round_trip(record, tmp_path):
    p = str(tmp_path / "a.scene.npz")
    save_scene(p, record)
    back = load_scene(p)
    _same_graph(record.lane_graph, back.lane_graph)
    assert back.lane_graph.speed_limit(0) == 13.4 and back.lane_graph.speed_limit(1) is None
    assert load_scene(p, with_sensors=False).lane_graph is not None
    p2 = str(tmp_path / "b.scene.npz")
    save_scene(p2, back)
    _same_graph(back.lane_graph, load_scene(p2).lane_graph)


def test_file_without_lane_graph_is_todays_format(record, tmp_path):
    """No lane graph: no ``lane_graph`` header key and no lane_graph_* member (byte-identical to the files
    written before the block existed: the suite comparison is in the report / docs), and it loads as None."""
    p = str(tmp_path / "old.scene.npz")
    save_scene(p, SceneRecord(record.metric, record.scene))
    with zipfile.ZipFile(p) as zf:
        names = {n[:-4] for n in zf.namelist()}
    assert not names & LANE_GRAPH_MEMBERS
    with np.load(p, allow_pickle=False) as z:
        assert "lane_graph" not in json.loads(z["header"].tobytes().decode())
    assert load_scene(p).lane_graph is None


def _rewrite(src, dst, mutate):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(arrays["header"].tobytes().decode())
    mutate(arrays, header)
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez_compressed(dst, **arrays)


@pytest.fixture()
def saved(record, tmp_path):
    p = str(tmp_path / "ok.scene.npz")
    save_scene(p, record)
    return p


def _set(name, value):
    def m(a, h):
        a[name] = value

    return m


def _nan_baseline(a, h):
    a["lane_graph_baseline_coords"] = a["lane_graph_baseline_coords"].copy()
    a["lane_graph_baseline_coords"][2, 0] = np.nan


def _drop(name):
    def m(a, h):
        del a[name]

    return m


def _header(edit):
    def m(a, h):
        edit(h["lane_graph"])

    return m


@pytest.mark.parametrize(
    "mutate, field, reason",
    [
        (_nan_baseline, "lane_graph_baseline_coords", "NaN"),
        (_set("lane_graph_baseline_offsets", np.array([0, 3, 4, 6, 9])), "lane_graph_baseline_offsets", ">= 3"),
        (_set("lane_graph_speed_limits", np.array([1.0, -2.0, 3.0, 4.0])), "lane_graph_speed_limits", "index 1"),
        (_set("lane_graph_speed_limits", np.array([1.0, 2.0])), "lane_graph_speed_limits", "shape"),
        (_set("lane_graph_polygon_coords", np.zeros((3, 2), np.int64)), "lane_graph_polygon_coords", "dtype"),
        (_drop("lane_graph_intersection_offsets"), "lane_graph_intersection_offsets", "missing"),
        (_header(lambda g: g.update(version=2)), "lane_graph.version", "unknown version"),
        (_header(lambda g: g["layers"].__setitem__(0, "ROADBLOCK")), "lane_graph.layers[0]", "LANE_CONNECTOR"),
        (_header(lambda g: g["tokens"].pop()), "lane_graph.layers", "layers for"),
        (_header(lambda g: g["tokens"].__setitem__(1, g["tokens"][0])), "lane_graph.tokens", "duplicate"),
        (lambda a, h: h.pop("lane_graph"), "lane_graph_", "without a 'lane_graph' header"),
    ],
)
@pytest.mark.slow
def test_corrupt_lane_graph_is_rejected(saved, tmp_path, mutate, field, reason):
    bad = str(tmp_path / "bad.scene.npz")
    _rewrite(saved, bad, mutate)
    with pytest.raises(SceneFormatError) as e:
        load_scene(bad)
    msg = str(e.value)
    assert bad in msg and f"field '{field}" in msg and reason in msg and "\n" not in msg


def test_json_import_export_carries_the_lane_graph(record, tmp_path):
    from navsim_drivedpo.cli.main import main

    src = str(tmp_path / "src.scene.npz")
    save_scene(src, SceneRecord(record.metric, None, record.lane_graph))
    js = str(tmp_path / "s.json")
    assert main(["scenes", "export-json", src, "--out", js]) == 0
    with open(js) as fh:
        doc = json.load(fh)
    assert [ln["token"] for ln in doc["lane_graph"]["lanes"]] == record.lane_graph.tokens
    back = str(tmp_path / "back.scene.npz")
    assert main(["scenes", "import-json", js, "--out", back]) == 0
    rec = load_scene(back)
    _same_graph(record.lane_graph, rec.lane_graph)  # same order here: the map lists the lanes in graph order
    assert rec.metric.map.tokens == record.metric.map.tokens  # the far lane / intersection stay out of the map
    # a JSON scene without the block imports without a lane graph
    del doc["lane_graph"]
    js2 = str(tmp_path / "plain.json")
    with open(js2, "w") as fh:
        json.dump(doc, fh)
    back2 = str(tmp_path / "plain.scene.npz")
    assert main(["scenes", "import-json", js2, "--out", back2]) == 0
    assert load_scene(back2).lane_graph is None


def test_json_import_rejects_a_bad_block(record, tmp_path):
    from navsim_drivedpo.scenes.scene_json import load_scene_json_with_lane_graph, save_scene_json

    js = str(tmp_path / "s.json")
    save_scene_json(js, record.metric, record.lane_graph)
    with open(js) as fh:
        doc = json.load(fh)
    doc["lane_graph"]["lanes"][1]["baseline"] = [[0.0, 0.0], [1.0, 0.0]]
    with open(js, "w") as fh:
        json.dump(doc, fh)
    with pytest.raises(SceneFormatError) as e:
        load_scene_json_with_lane_graph(js)
    assert js in str(e.value) and "lane_graph.lanes[1].baseline" in str(e.value)


def test_reactive_fixture_scores_the_same_through_a_scene_file(tmp_path):
    """A NAVSIM-parity reactive fixture (pdm-scene/1 with a lane graph) imported as a scene file and exported back
    gives the same reactive EPDMS."""
    import os

    from navsim_drivedpo.cli.main import main
    from navsim_drivedpo.scenes.scene_json import load_scene_json_with_lane_graph
    from navsim_drivedpo.scoring.v2.reactive import score_candidates_v2_reactive

    src = os.path.join(
        os.path.dirname(__file__), "..", "fixtures", "navsim_v2_reactive", "scenes", "straight_3lane_lead.json"
    )
    npz, js = str(tmp_path / "f.scene.npz"), str(tmp_path / "f.json")
    assert main(["scenes", "import-json", src, "--out", npz]) == 0
    assert main(["scenes", "export-json", npz, "--out", js]) == 0
    m0, g0 = load_scene_json_with_lane_graph(src)
    rec = load_scene(npz, with_sensors=False)
    m2, g2 = load_scene_json_with_lane_graph(js)
    cands = np.stack([m0.human_trajectory, 0.8 * m0.human_trajectory])
    want = score_candidates_v2_reactive(m0, cands, 0.5, g0).score
    for m, g in ((rec.metric, rec.lane_graph), (m2, g2)):
        np.testing.assert_array_equal(score_candidates_v2_reactive(m, cands, 0.5, g).score, want)
