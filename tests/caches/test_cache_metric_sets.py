"""Per-anchor caches of NAVSIM v2 one-stage sub-scores (metric set v2) beside the unchanged v1.1 format."""

import json
import os
import pickle

import numpy as np
import pytest

from fault_injection import FAKE
from navsim_drivedpo.caches import CacheError, PDMSCache, export_gtrs, import_gtrs
from navsim_drivedpo.caches.format import LAYOUT, PackError, check_header, make_header, as_anchors, pack_scores
from navsim_drivedpo.caches.packing import PACKING_V1_1, PACKING_V2, packing_for
from navsim_drivedpo.caches.verify import cache_stats, verify_cache
from navsim_drivedpo.scoring.metric_sets import V1_1, V2, get_metric_set

from cachehelpers import make_anchors

V2_NAVSIM = [
    "no_at_fault_collisions",
    "drivable_area_compliance",
    "driving_direction_compliance",
    "traffic_light_compliance",
    "ego_progress",
    "time_to_collision_within_bound",
    "lane_keeping",
    "history_comfort",
]


def random_scores(ms, n, rng):
    out = {m: rng.choice(np.asarray(vals), n) for m, vals in ms.discrete_values.items()}
    out["ep"] = rng.uniform(0, 1, n)
    out["ep"][:3] = [0.0, 1.0, 0.5]
    return out


def test_v1_1_layout_and_header_are_the_historic_ones():
    """Every cache written before metric sets existed must still open: v1.1 layout and header unchanged."""
    assert LAYOUT == {
        "row": "one row per scene, 3*N bytes: flags uint8[N] then ep <u2[N]",
        "bytes_per_anchor": 3,
        "flags": {
            "nc": {"bit": 0, "width": 2, "values": [0.0, 0.5, 1.0], "code": "index into values"},
            "ddc": {"bit": 2, "width": 2, "values": [0.0, 0.5, 1.0], "code": "index into values"},
            "dac": {"bit": 4, "width": 1, "values": [0.0, 1.0], "code": "0/1"},
            "ttc": {"bit": 5, "width": 1, "values": [0.0, 1.0], "code": "0/1"},
            "c": {"bit": 6, "width": 1, "values": [0.0, 1.0], "code": "0/1"},
        },
        "flags_reserved_mask": 0x80,
        "ep": {"dtype": "<u2", "scale": 65535, "quantisation": "round(ep * 65535)"},
        "pdms": "nc * dac * (5 * ep + 5 * ttc + 2 * c) / 12",
    }
    a = as_anchors(make_anchors(8))
    h = make_header(a, "v", ["t1", "t2"], 4, "scenes")
    assert "metric_set" not in h and h["metrics"] == ["nc", "dac", "ddc", "ep", "ttc", "c"]
    assert make_header(a, "v", ["t1", "t2"], 4, "scenes", metric_set="v1.1") == h


def test_v1_1_packing_bytes_unchanged():
    rng = np.random.default_rng(0)
    s = random_scores(V1_1, 64, rng)
    row = pack_scores(s, 64)
    flags = np.frombuffer(row[:64], np.uint8)
    ep = np.frombuffer(row[64:], "<u2")
    want = (
        np.round(s["nc"] * 2).astype(np.uint8)
        | (np.round(s["ddc"] * 2).astype(np.uint8) << 2)
        | (s["dac"].astype(np.uint8) << 4)
        | (s["ttc"].astype(np.uint8) << 5)
        | (s["c"].astype(np.uint8) << 6)
    )
    np.testing.assert_array_equal(flags, want)
    np.testing.assert_array_equal(ep, np.rint(s["ep"] * 65535).astype(np.uint16))


def test_v2_round_trip_and_epdms():
    rng = np.random.default_rng(1)
    n = 500
    s = random_scores(V2, n, rng)
    row = np.frombuffer(PACKING_V2.pack(s, n), np.uint8)
    assert row.size == 3 * n
    flags, word = PACKING_V2.split(row, n)
    out = PACKING_V2.unpack(flags, word)
    for m in V2.discrete_values:
        np.testing.assert_array_equal(out[m], s[m], err_msg=m)
    assert np.max(np.abs(out["ep"] - s["ep"])) <= 0.5 / 32767 + 1e-15
    want = s["nc"] * s["dac"] * s["tlc"] * s["ddc"] * (5 * s["ep"] + 5 * s["ttc"] + 2 * s["lk"] + 2 * s["hc"]) / 14
    err = np.max(np.abs(out["epdms"] - want))
    assert err <= PACKING_V2.score_bound + 1e-12 and PACKING_V2.score_bound < 6e-6
    assert out["pdms"] is out["epdms"]  # the key every training target reads
    assert set(out) == set(V2.names) | {"epdms", "pdms"}
    # every discrete v2 metric moves the score (multipliers zero it, LK / HC take 2/14 off)
    base = {m: np.ones(1) for m in V2.names}
    for m in V2.multipliers:
        assert V2.score({**base, m: np.zeros(1)})[0] == 0.0
    for m in ("lk", "hc"):
        assert V2.score({**base, m: np.zeros(1)})[0] == pytest.approx(12 / 14)


def test_v2_pack_refuses_bad_values():
    n = 4
    s = {m: np.ones(n) for m in V2.names}
    bad = dict(s, tlc=np.array([1.0, 0.5, 1.0, 1.0]))
    with pytest.raises(PackError, match=r"TLC value 0.5 at anchor 1"):
        PACKING_V2.pack(bad, n)
    with pytest.raises(PackError, match="LK missing"):
        PACKING_V2.pack({k: v for k, v in s.items() if k != "lk"}, n)
    with pytest.raises(PackError, match="EP has a non-finite value at anchor 2"):
        PACKING_V2.pack(dict(s, ep=np.array([1, 1, np.nan, 1.0])), n)
    # invalid code detection: NC / DDC code 3
    flags = np.array([0x03, 0x0C, 0xF0, 0x00], np.uint8)
    np.testing.assert_array_equal(PACKING_V2.invalid(flags), [True, True, False, False])


def test_header_refuses_mixed_metric_set(tmp_path):
    a = as_anchors(make_anchors(8))
    h = make_header(a, "v", ["t"], 4, "scenes", metric_set="v2")
    assert h["metric_set"] == "v2" and h["metrics"] == list(V2.names) and h["layout"] == PACKING_V2.layout()
    check_header(h, "h.json")
    with pytest.raises(CacheError, match="differs from this build's v2 packing layout"):
        check_header(dict(h, layout=LAYOUT), "h.json")
    with pytest.raises(CacheError, match="h.json: header field 'metric_set'"):
        check_header(dict(h, metric_set="v9"), "h.json")
    with pytest.raises(ValueError, match="is not one of"):
        get_metric_set("epdms3")
    assert packing_for("v2.2") is PACKING_V2 and packing_for(None) is PACKING_V1_1


def _v2_pickle(tmp_path, n, tokens, rng, extra=True):
    data = {}
    for t in tokens:
        s = random_scores(V2, n, rng)
        entry = {V2.navsim_names[m]: s[m].astype(np.float32) for m in V2.names}
        if extra:  # a GTRS v2 file may carry these; the cache derives the EPDMS itself
            entry["two_frame_extended_comfort"] = np.ones(n, np.float32)
            entry["pdm_score"] = np.zeros(n, np.float32)
        data[t] = entry
    p = tmp_path / "v2.pkl"
    p.write_bytes(pickle.dumps(data, protocol=4))
    return str(p), data


def test_v2_gtrs_import_export_verify_stats(tmp_path):
    rng = np.random.default_rng(2)
    n = 48
    anchors = make_anchors(n)
    tokens = [f"tok{i:02d}" for i in range(7)]
    pkl, data = _v2_pickle(tmp_path, n, tokens, rng)
    out = str(tmp_path / "c2")
    r = import_gtrs(pkl, anchors, out, shard_size=3, metric_set="v2")
    assert r.ok and r.scenes_scored == 7
    header = json.load(open(os.path.join(out, "header.json")))
    assert header["metric_set"] == "v2"
    c = PDMSCache(out)
    assert c.metric_set == "v2" and c.metrics == V2.names and c.tokens == tokens
    g = c.get("tok03")
    for m in V2.names:
        np.testing.assert_allclose(g[m], data["tok03"][V2.navsim_names[m]], atol=0.5 / 32767 + 1e-7)
    many = c.get_many(["tok01", "tok05"])
    assert many["epdms"].shape == (2, n)
    np.testing.assert_array_equal(many["epdms"][1], c.get("tok05")["epdms"])
    assert verify_cache(out, anchors=anchors) == []
    st = cache_stats(out)
    assert st["metric_set"] == "v2" and st["score_name"] == "epdms" and set(st["metrics"]) == set(V2.names)
    assert abs(sum(st["metrics"]["tlc"].values()) - 1.0) < 1e-12
    # export writes NAVSIM v2 names, re-import gives the same bytes
    pkl2 = str(tmp_path / "back.pkl")
    assert export_gtrs(out, pkl2) == 7
    back = pickle.load(open(pkl2, "rb"))
    assert sorted(back["tok00"]) == sorted(V2_NAVSIM)
    out2 = str(tmp_path / "c2b")
    assert import_gtrs(pkl2, anchors, out2, shard_size=3, metric_set="v2").ok
    for f in sorted(os.listdir(os.path.join(out, "shards"))):
        assert open(os.path.join(out, "shards", f), "rb").read() == open(os.path.join(out2, "shards", f), "rb").read()
    # a corrupt NC code is found by verify
    shard = os.path.join(out, "shards", sorted(os.listdir(os.path.join(out, "shards")))[0])
    raw = bytearray(open(shard, "rb").read())
    raw[5] = (raw[5] & 0xFC) | 0x03
    open(shard, "wb").write(bytes(raw))
    assert any("invalid packed flag" in p for p in verify_cache(out, checksums=False))


def test_v2_pickle_imported_as_v1_fails_with_hint(tmp_path):
    rng = np.random.default_rng(3)
    pkl, _ = _v2_pickle(tmp_path, 16, ["a", "b"], rng, extra=False)
    r = import_gtrs(pkl, make_anchors(16), str(tmp_path / "c1"), shard_size=2)
    assert not r.ok and "import with --metric-set v2" in r.failed["a"]
    v1 = {"a": {n: np.ones(16, np.float32) for n in V1_1.navsim_names.values()}}
    p1 = tmp_path / "v1.pkl"
    p1.write_bytes(pickle.dumps(v1))
    r = import_gtrs(str(p1), make_anchors(16), str(tmp_path / "c3"), shard_size=2, metric_set="v2")
    assert not r.ok and "import with --metric-set v1.1" in r.failed["a"]


def test_build_v2_cache_from_scenes(cache_env, tmp_path):
    """cache build --metric-set v2: our EPDMS scorer per scene, packed in the v2 layout; rows = the scorer's."""
    from navsim_drivedpo.caches import build_cache
    from navsim_drivedpo.caches.scorers import V2_SCORER
    from navsim_drivedpo.scenes.io import list_scene_files, load_scene
    from navsim_drivedpo.scoring.v2 import SCORER_VERSION, score_candidates_v2

    out = str(tmp_path / "v2")
    r = build_cache(
        out, cache_env["a40"], scenes_dir=cache_env["scenes"], shard_size=4, metric_set="v2", progress=False
    )
    assert r.ok and r.scenes_scored == 10 and r.scorer_version == SCORER_VERSION
    c = PDMSCache(out)
    assert c.metric_set == "v2" and json.load(open(os.path.join(out, "header.json")))["metric_set"] == "v2"
    c.check_scorer_version()  # the v2 scorer's version is the current one
    anchors = np.load(cache_env["a40"])
    f = list_scene_files(cache_env["scenes"])[3]
    m = load_scene(f, with_sensors=False).metric
    res = score_candidates_v2(m, anchors, 0.1)
    g = c.get(m.token)
    for k in V2.discrete_values:
        np.testing.assert_array_equal(g[k], getattr(res, k), err_msg=k)
    assert np.max(np.abs(g["ep"] - res.ep)) <= 0.5 / 32767 + 1e-12
    assert np.max(np.abs(g["epdms"] - res.score)) <= PACKING_V2.score_bound + 1e-12  # no previous frame: no EC
    assert verify_cache(out, scenes_dir=cache_env["scenes"], anchors=cache_env["a40"]) == []
    # resuming the same build is a no-op; a v1.1 build into it is refused (header differs)
    again = build_cache(
        out, cache_env["a40"], scenes_dir=cache_env["scenes"], shard_size=4, metric_set="v2", progress=False
    )
    assert again.shards_built == 0
    with pytest.raises(CacheError):
        build_cache(out, cache_env["a40"], scenes_dir=cache_env["scenes"], shard_size=4, progress=False)
    # a v1.1 scorer cannot fill a v2 cache
    with pytest.raises(CacheError, match="produces the v1.1 metric set"):
        build_cache(
            str(tmp_path / "bad"),
            cache_env["a40"],
            scenes_dir=cache_env["scenes"],
            score_fn=FAKE,
            metric_set="v2",
            progress=False,
        )
    assert V2_SCORER.endswith(":score_candidates_v2")


@pytest.mark.slow
def test_build_v2_with_workers_is_byte_identical(cache_env, tmp_path):
    from navsim_drivedpo.caches import build_cache

    from cachehelpers import assert_same_dir

    a = str(tmp_path / "w1")
    b = str(tmp_path / "w2")
    kw = dict(scenes_dir=cache_env["scenes"], shard_size=4, metric_set="v2", progress=False)
    assert build_cache(a, cache_env["a8"], **kw).ok
    assert build_cache(b, cache_env["a8"], workers=2, **kw).ok
    assert_same_dir(a, b)
