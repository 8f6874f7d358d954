import itertools

import numpy as np
import pytest

from navsim_drivedpo.caches.format import (
    BYTES_PER_ANCHOR,
    EP_SCALE,
    PDMS_MAX_ERROR,
    PDMS_QUANT_BOUND,
    CacheError,
    PackError,
    check_anchor_array,
    invalid_flags,
    load_anchors,
    pack_scores,
    pdms,
    plan_shards,
    split_row,
    unpack_flags,
    vocab_hash,
)
from fault_injection import fake_scores


def _all_discrete(n_ep):
    """Every combination of discrete values, each with n_ep EP values."""
    combos = list(itertools.product((0, 0.5, 1), (0, 1), (0, 0.5, 1), (0, 1), (0, 1)))
    nc, dac, ddc, ttc, c = (np.repeat(np.array(x, float), n_ep) for x in zip(*combos))
    return dict(nc=nc, dac=dac, ddc=ddc, ttc=ttc, c=c), len(combos) * n_ep


def test_pack_round_trip_and_size():
    s = fake_scores("tok", np.zeros((1000, 8, 3)))
    row = pack_scores(s, 1000)
    assert len(row) == BYTES_PER_ANCHOR * 1000 == 3000
    flags, ep = split_row(np.frombuffer(row, np.uint8), 1000)
    out = unpack_flags(flags, ep)
    for m in ("nc", "dac", "ddc", "ttc", "c"):
        np.testing.assert_array_equal(out[m], getattr(s, m))
    assert np.max(np.abs(out["ep"] - s.ep)) <= 0.5 / EP_SCALE + 1e-15
    assert not invalid_flags(flags).any()


def test_ep_quantisation_bound_on_pdms():
    # worst case: EP exactly between two quanta, under every combination of the discrete metrics
    base, n = _all_discrete(200)
    rng = np.random.default_rng(0)
    k = rng.integers(0, EP_SCALE, n)
    ep = (k + 0.5 - 1e-9) / EP_SCALE
    ep = np.concatenate([ep, rng.random(n), [0.0, 1.0]])
    sc = {m: np.concatenate([v, v, [1.0, 1.0]]) for m, v in base.items()}
    sc["ep"] = ep
    N = len(ep)
    flags, epq = split_row(np.frombuffer(pack_scores(sc, N), np.uint8), N)
    got = unpack_flags(flags, epq)["pdms"]
    exact = pdms(sc["nc"], sc["dac"], ep, sc["ttc"], sc["c"])
    err = np.max(np.abs(got - exact))
    assert err <= PDMS_QUANT_BOUND + 1e-12
    assert PDMS_QUANT_BOUND < PDMS_MAX_ERROR == 1e-3
    assert err > 0.9 * PDMS_QUANT_BOUND  # the bound is tight (the test really hit the worst case)
    # discrete values decode exactly
    for m in ("nc", "dac", "ddc", "ttc", "c"):
        np.testing.assert_array_equal(unpack_flags(flags, epq)[m], sc[m])


def test_pdms_formula_ignores_ddc():
    sc = dict(
        nc=np.array([1.0, 1, 0.5]),
        dac=np.array([1.0, 1, 1]),
        ddc=np.array([0.0, 1, 1]),
        ep=np.array([1.0, 1, 0]),
        ttc=np.array([1.0, 1, 1]),
        c=np.array([1.0, 1, 0]),
    )
    out = unpack_flags(*split_row(np.frombuffer(pack_scores(sc), np.uint8), 3))
    np.testing.assert_allclose(out["pdms"], [1.0, 1.0, 0.5 * 5 / 12])


@pytest.mark.parametrize(
    "metric,value,msg",
    [
        ("nc", 0.3, "NC value 0.3"),
        ("dac", 0.5, "DAC value 0.5"),
        ("ep", 1.2, "EP value 1.2"),
        ("ttc", np.nan, "TTC has a non-finite"),
    ],
)
def test_pack_rejects_bad_values(metric, value, msg):
    s = fake_scores("t", np.zeros((5, 8, 3)))
    sc = {m: getattr(s, m).copy() for m in ("nc", "dac", "ddc", "ep", "ttc", "c")}
    sc[metric][2] = value
    with pytest.raises(PackError, match=msg):
        pack_scores(sc, 5)


def test_pack_rejects_wrong_shape():
    s = fake_scores("t", np.zeros((5, 8, 3)))
    with pytest.raises(PackError, match=r"shape \(5,\), expected \(6,\)"):
        pack_scores(s, 6)


def test_invalid_flags():
    f = np.array([0x00, 0x7A, 0x80, 0x03, 0x0C], np.uint8)
    np.testing.assert_array_equal(invalid_flags(f), [False, False, True, True, True])


def test_anchor_loading_and_validation(tmp_path):
    a = np.zeros((4, 40, 3), np.float32)
    p = tmp_path / "a.npy"
    np.save(p, a)
    got = load_anchors(str(p))
    assert got.interval_s == 0.1 and got.poses.dtype == np.float64 and got.num == 4
    assert got.sha256 == vocab_hash(a.astype(np.float64)) == vocab_hash(a)
    assert check_anchor_array(np.zeros((4, 8, 3))).interval_s == 0.5
    assert vocab_hash(np.zeros((4, 8, 3))) != vocab_hash(np.zeros((8, 4, 3)))  # the shape is part of the hash
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 10, 3)))
    with pytest.raises(CacheError, match=r"bad\.npy.*shape \(4, 10, 3\)"):
        load_anchors(str(bad))
    nan = tmp_path / "nan.npy"
    b = np.zeros((2, 8, 3))
    b[1, 3, 0] = np.nan
    np.save(nan, b)
    with pytest.raises(CacheError, match=r"nan\.npy.*non-finite.*\(1, 3, 0\)"):
        load_anchors(str(nan))
    obj = tmp_path / "obj.npy"
    np.save(obj, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(CacheError, match=r"obj\.npy: not a readable"):
        load_anchors(str(obj))
    with pytest.raises(CacheError, match="not found"):
        load_anchors(str(tmp_path / "missing.npy"))


def test_public_vocab(vocab_8192_path):
    a = load_anchors(vocab_8192_path)
    assert a.poses.shape == (8192, 40, 3) and a.interval_s == 0.1 and len(a.sha256) == 64


def test_plan_is_sorted_chunks():
    assert plan_shards(["c", "a", "e", "b", "d"], 2) == [["a", "b"], ["c", "d"], ["e"]]
    with pytest.raises(CacheError):
        plan_shards(["a"], 0)
