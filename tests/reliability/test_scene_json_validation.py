"""The pdm-scene/1 importer checks every type and range before computing (issue 15): each bad value is a
SceneFormatError naming the JSON file and the field path, and `drivedpo scenes import-json` / `score` print
one line and exit 2 -- no ZeroDivisionError, OverflowError or GEOSException, no output file."""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest

from navsim_drivedpo.cli.main import main
from navsim_drivedpo.common.errors import SceneFormatError
from navsim_drivedpo.scenes.scene_json import MAX_JSON_DEPTH, load_scene_json, scene_from_json_dict

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
SCENE_JSON = os.path.join(ROOT, "tests", "fixtures", "scenes_json", "straight_3lane_lead.json")
CANDS = os.path.join(ROOT, "tests", "fixtures", "navsim", "candidates_small.npy")


@pytest.fixture(scope="module")
def doc():
    with open(SCENE_JSON) as fh:
        return json.load(fh)


def _known_polygon(d):
    return next(i for i, p in enumerate(d["map"]["polygons"]) if p["layer"] == "ROADBLOCK")


def _near_ego(d, ring):
    x, y = d["ego"]["rear_axle"]["x"], d["ego"]["rear_axle"]["y"]
    return [[x + a, y + b] for a, b in ring]


def _set(d, path, value):
    *head, last = path
    for k in head:
        d = d[k]
    d[last] = value


# (id, mutation of the document, the field path the error must name, a word of the reason)
CASES = [
    ("interval_zero", lambda d: _set(d, ["tracked_objects", "interval_s"], 0), "tracked_objects.interval_s", "must be"),
    ("interval_negative", lambda d: _set(d, ["tracked_objects", "interval_s"], -0.1), "tracked_objects.interval_s", ""),
    ("interval_1e300", lambda d: _set(d, ["tracked_objects", "interval_s"], 1e300), "tracked_objects.interval_s", ""),
    (
        "interval_string",
        lambda d: _set(d, ["tracked_objects", "interval_s"], "0.1"),
        "tracked_objects.interval_s",
        "number",
    ),
    ("radius_negative", lambda d: _set(d, ["map", "radius"], -5.0), "map.radius", "below"),
    ("radius_zero", lambda d: _set(d, ["map", "radius"], 0.0), "map.radius", "> 0"),
    ("radius_nan", lambda d: _set(d, ["map", "radius"], float("nan")), "map.radius", "non-finite"),
    ("time_us_1e40_float", lambda d: _set(d, ["ego", "time_us"], 1e40), "ego.time_us", "integer"),
    ("time_us_1e40_int", lambda d: _set(d, ["ego", "time_us"], 10**40), "ego.time_us", "above"),
    ("time_us_negative", lambda d: _set(d, ["ego", "time_us"], -1), "ego.time_us", "below"),
    ("ego_x_1e300", lambda d: _set(d, ["ego", "rear_axle", "x"], 1e300), "ego.rear_axle.x", "above"),
    ("ego_speed_1e300", lambda d: _set(d, ["ego", "velocity", "x"], 1e300), "ego.velocity.x", "above"),
    (
        "polygon_1e300",
        lambda d: _set(d, ["map", "polygons", _known_polygon(d), "exterior", 0, 0], 1e300),
        "exterior[0][0]",
        "beyond",
    ),
    (
        "object_x_1e300",
        lambda d: _set(d, ["tracked_objects", "frames", 0, 0, "x"], 1e300),
        "tracked_objects.frames[0][0].x",
        "above",
    ),
    (
        "object_in_an_unused_frame",  # frames between 0, 0.5, ... s are not used but still checked
        lambda d: _set(d, ["tracked_objects", "frames", 3, 0, "vx"], "fast"),
        "tracked_objects.frames[3][0].vx",
        "number",
    ),
    ("centerline_1e300", lambda d: _set(d, ["centerline", 1, 1], 1e300), "centerline[1][1]", "beyond"),
    (
        "reference_1e300",
        lambda d: _set(d, ["reference_trajectory", "states", 7, 0], -1e300),
        "reference_trajectory.states[7][0]",
        "beyond",
    ),
    ("traffic_lights_list", lambda d: _set(d, ["traffic_lights"], [["lc_1"]]), "traffic_lights", "an object"),
    (
        "red_ids_int",
        lambda d: _set(d, ["traffic_lights", "red_lane_connector_ids"], [[7]]),
        "traffic_lights.red_lane_connector_ids[0][0]",
        "string",
    ),
    ("lane_id_int", lambda d: _set(d, ["route", "lane_ids", 0], 12), "route.lane_ids[0]", "string"),
    (
        "object_token_int",
        lambda d: _set(d, ["tracked_objects", "frames", 0, 0, "token"], 3),
        "tracked_objects.frames[0][0].token",
        "string",
    ),
    ("polygon_token_int", lambda d: _set(d, ["map", "polygons", _known_polygon(d), "token"], 3), ".token", "string"),
    ("token_int", lambda d: _set(d, ["token"], 5), "token", "string"),
    (
        "frames_not_lists",
        lambda d: _set(d, ["tracked_objects", "frames", 2], {"a": 1}),
        "tracked_objects.frames[2]",
        "list",
    ),
    ("ego_not_object", lambda d: _set(d, ["ego"], [1, 2]), "ego", "an object"),
    ("rear_axle_not_object", lambda d: _set(d, ["ego", "rear_axle"], 3), "ego.rear_axle", "an object"),
    ("vehicle_not_object", lambda d: _set(d, ["vehicle"], "pacifica"), "vehicle", "an object"),
    ("row_too_short", lambda d: _set(d, ["centerline", 0], [1.0]), "centerline[0]", "expected 3 numbers"),
    ("exterior_bool", lambda d: _set(d, ["centerline", 0, 0], True), "centerline[0][0]", "number"),
    (
        "degenerate_polygon",
        lambda d: _set(d, ["map", "polygons", _known_polygon(d), "exterior"], _near_ego(d, [[0, 0], [1, 1], [2, 2]])),
        "exterior",
        "degenerate",
    ),
    (
        "duplicate_reference_columns",
        lambda d: _set(d, ["reference_trajectory", "columns"], ["x", "x", "heading", "vx", "vy", "ax", "ay", "t"]),
        "reference_trajectory.columns",
        "duplicate",
    ),
]


@pytest.mark.parametrize("mutate,field,reason", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_values_are_refused_naming_file_field_and_reason(doc, tmp_path, mutate, field, reason):
    d = copy.deepcopy(doc)
    mutate(d)
    p = str(tmp_path / "bad.json")
    with open(p, "w") as fh:
        json.dump(d, fh)
    with pytest.raises(SceneFormatError) as e:
        load_scene_json(p)
    assert e.value.path == p and field in e.value.field and reason in e.value.reason, str(e.value)
    assert str(e.value).startswith(f"{p}: field '")


@pytest.mark.parametrize("case", ["interval_zero", "time_us_1e40_int", "polygon_1e300", "traffic_lights_list"])
def test_cli_import_json_and_score_print_one_line_and_exit_2(doc, tmp_path, capsys, case):
    mutate, field = {c[0]: c[1:3] for c in CASES}[case]
    d = copy.deepcopy(doc)
    mutate(d)
    p = str(tmp_path / "bad.json")
    with open(p, "w") as fh:
        json.dump(d, fh)
    out = str(tmp_path / "x.scene.npz")
    for argv in (
        ["scenes", "import-json", p, "--out", out],
        ["score", "--scene", p, "--candidates", CANDS, "--interval", "0.5", "--out", str(tmp_path / "s.npz")],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"drivedpo: error: {p}: field '") and err.count("\n") == 1, err
        assert field in err and "Traceback" not in err
    assert not os.path.exists(out) and not os.path.exists(tmp_path / "s.npz")


def test_deep_nesting_is_refused_before_parsing(doc, tmp_path):
    p = str(tmp_path / "deep.json")
    text = json.dumps(doc)
    deep = "[" * 100_000 + "]" * 100_000  # the parser would hit RecursionError
    with open(p, "w") as fh:
        fh.write(text[:-1] + ', "description_extra": ' + deep + "}")
    with pytest.raises(SceneFormatError, match="nested more than") as e:
        load_scene_json(p)
    assert e.value.field == "<file>"
    ok = str(tmp_path / "ok.json")
    with open(ok, "w") as fh:  # brackets inside strings do not count
        fh.write(text[:-1] + ', "note": "' + "[" * (MAX_JSON_DEPTH + 5) + '"}')
    load_scene_json(ok)


def test_not_utf8_and_not_an_object(tmp_path):
    p = tmp_path / "b.json"
    p.write_bytes(b'{"format": "pdm-scene/1", "name": "\xff"}')
    with pytest.raises(SceneFormatError, match="not UTF-8"):
        load_scene_json(str(p))
    with pytest.raises(SceneFormatError, match="format"):
        scene_from_json_dict([1, 2], "x.json")


def test_valid_files_import_unchanged(doc):
    """Nulls where a field is optional still mean 'absent', as before."""
    d = copy.deepcopy(doc)
    base = scene_from_json_dict(copy.deepcopy(doc), "a.json")
    d["traffic_lights"] = None
    d["reference_origin"] = None
    for p in d["map"]["polygons"]:
        if "roadblock_id" in p and p["layer"] not in ("LANE", "LANE_CONNECTOR"):
            p["roadblock_id"] = None
    m = scene_from_json_dict(d, "a.json")
    assert m.reference_origin == "navsim" and m.map.tokens == base.map.tokens
    np.testing.assert_array_equal(m.reference, base.reference)


def test_empty_and_bogus_candidates_files(tmp_path, capsys):
    empty = tmp_path / "empty.npy"
    empty.write_bytes(b"")
    lie = tmp_path / "lie.npy"  # header claims 80 GB, the file holds 24 bytes
    hdr = b"\x93NUMPY\x01\x00v\x00" + b"{'descr': '<f8', 'fortran_order': False, 'shape': (10000000000, 1, 1), }"
    lie.write_bytes(hdr.ljust(10 + 118, b" ")[:127] + b"\n" + bytes(24))
    for f, why in ((empty, "empty file"), (lie, "npy header claims"), ("/dev/zero", "not a regular file")):
        rc = main(
            [
                "score",
                "--scene",
                SCENE_JSON,
                "--candidates",
                str(f),
                "--interval",
                "0.5",
                "--out",
                str(tmp_path / "o.npz"),
            ]
        )
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and str(f) in err and why in err, err


def test_polygons_the_scorer_accepts_import_and_far_degenerate_ones_are_dropped(doc):
    """A self-intersecting polygon (the synthetic suite has them; NAVSIM scores them) imports; a zero-area one
    outside the map square is dropped like NAVSIM drops it, inside it is refused (test above)."""
    d = copy.deepcopy(doc)
    i = _known_polygon(d)
    d["map"]["polygons"][i]["exterior"] = _near_ego(d, [[0, 0], [4, 3], [4, 0], [0, 1]])
    assert d["map"]["polygons"][i]["token"] in scene_from_json_dict(d, "a.json").map.tokens
    d["map"]["polygons"][i]["exterior"] = _near_ego(d, [[5000, 0], [5001, 1], [5002, 2]])
    assert d["map"]["polygons"][i]["token"] not in scene_from_json_dict(d, "a.json").map.tokens


@pytest.mark.slow
def test_every_exported_synthetic_scene_imports(tmp_path):
    """Export then import: the importer's checks refuse none of the project's own scenes (one per family)."""
    from navsim_drivedpo.scenes.scene_json import scene_to_json_dict
    from navsim_drivedpo.synthetic.generator import FAMILIES, generate_scene

    for k, fam in enumerate(FAMILIES):
        for i in range(3):
            m = generate_scene(fam, 0, k + len(FAMILIES) * i).metric
            back = scene_from_json_dict(json.loads(json.dumps(scene_to_json_dict(m))), f"{fam}.json")
            assert back.map.tokens == m.map.tokens and back.token == m.token
