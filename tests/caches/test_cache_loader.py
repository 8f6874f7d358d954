import os
import pickle

import numpy as np
import pytest

from navsim_drivedpo.caches import CacheCorruptError, CacheError, PDMSCache, verify_cache
from navsim_drivedpo.caches.format import load_anchors


def test_api(cache_env):
    c = PDMSCache(cache_env["ref"])
    toks = c.tokens
    assert toks == sorted(toks) and len(c) == 10 and toks[0] in c and "nope" not in c and list(c) == toks
    assert c.vocab_hash == load_anchors(cache_env["a40"]).sha256
    g = c.get(toks[0])
    assert set(g) == {"nc", "dac", "ddc", "ep", "ttc", "c", "pdms"}
    assert all(v.shape == (48,) and v.dtype == np.float64 for v in g.values())
    assert c.get(toks[0], dtype=np.float32)["pdms"].dtype == np.float32
    b = c.get_many(toks[:4])
    assert b["pdms"].shape == (4, 48)
    np.testing.assert_array_equal(b["pdms"][1], c.get(toks[1])["pdms"])
    c.check_vocab(cache_env["a40"])
    with pytest.raises(CacheError, match="different anchor vocabulary"):
        c.check_vocab(cache_env["a8"])


def test_missing_token_error_names_token_and_dir(cache_env):
    c = PDMSCache(cache_env["ref"])
    with pytest.raises(KeyError) as e:
        c.get("deadbeef")
    assert "deadbeef" in str(e.value) and c.dir in str(e.value)


def test_lazy_maps_and_pickle(cache_env):
    c = PDMSCache(cache_env["ref"])
    assert c._maps == {}
    t = c.tokens[-1]
    want = c.get(t)
    assert len(c._maps) == 1  # only the shard holding t was mapped
    c2 = pickle.loads(pickle.dumps(c))
    assert c2._maps == {}
    np.testing.assert_array_equal(c2.get(t)["pdms"], want["pdms"])


def test_truncated_shard_detected(copy_ref):
    d = copy_ref()
    p = os.path.join(d, "shards", "shard-00001.bin")
    with open(p, "r+b") as fh:
        fh.truncate(os.path.getsize(p) - 5)
    c = PDMSCache(d)
    tok = [t for t in c.tokens if c._where[t][0] == 1][0]
    with pytest.raises(
        CacheCorruptError, match=r"shard-00001\.bin: shard is \d+ bytes, the index expects \d+.*truncated"
    ):
        c.get(tok)
    c.get(c.tokens[0])  # other shards still load
    probs = verify_cache(d)
    assert any("shard-00001.bin" in p and "truncated" in p for p in probs)


def test_corrupt_bytes_detected(copy_ref):
    d = copy_ref()
    p = os.path.join(d, "shards", "shard-00000.bin")
    raw = bytearray(open(p, "rb").read())
    raw[100] ^= 0x01  # inside row 0's EP plane: only the checksum can see this
    raw[3 * 48 + 5] = 0xFF  # row 1's flags of anchor 5: an impossible packing
    open(p, "wb").write(bytes(raw))
    c = PDMSCache(d, check_sha256=False)  # the flag check alone
    t0, t1 = c.tokens[0], c.tokens[1]
    with pytest.raises(CacheCorruptError, match=f"invalid packed flags 0xff for token '{t1}' anchor 5"):
        c.get(t1)
    with pytest.raises(CacheCorruptError, match="checksum mismatch"):
        PDMSCache(d).get(t0)  # checksums are on by default
    probs = verify_cache(d)
    assert any("sha256 mismatch" in p for p in probs) and any("invalid packed flag" in p for p in probs)


def test_incomplete_cache_refused_unless_allowed(copy_ref):
    import json

    d = copy_ref()
    ip = os.path.join(d, "index.json")
    idx = json.load(open(ip))
    idx["shards"], idx["complete"] = idx["shards"][:2], False
    open(ip, "w").write(json.dumps(idx))
    with pytest.raises(CacheError, match="has not finished"):
        PDMSCache(d)
    assert len(PDMSCache(d, allow_incomplete=True)) == 6
    assert any("incomplete" in p for p in verify_cache(d))


class _DS:
    def __init__(self, cache):
        self.cache = cache
        self.tokens = cache.tokens

    def __len__(self):
        return len(self.tokens)

    def __getitem__(self, i):
        s = self.cache.get(self.tokens[i], dtype=np.float32)
        return i, os.getpid(), s["pdms"], s["nc"]


def test_dataloader_workers(cache_env):
    torch = pytest.importorskip("torch")
    from torch.utils.data import DataLoader

    c = PDMSCache(cache_env["ref"])
    c.get(c.tokens[0])  # the parent has a map open before the fork: children must not reuse it blindly
    dl = DataLoader(_DS(c), batch_size=3, num_workers=2, shuffle=False)
    seen, pids = {}, set()
    for idx, pid, pdms, nc in dl:
        assert pdms.shape[1] == 48 and pdms.dtype == torch.float32
        pids.update(int(p) for p in pid)
        for k, i in enumerate(idx.tolist()):
            seen[i] = pdms[k].numpy()
    assert len(seen) == 10 and len(pids) == 2 and os.getpid() not in pids
    for i, t in enumerate(c.tokens):
        np.testing.assert_array_equal(seen[i], c.get(t)["pdms"].astype(np.float32))


@pytest.mark.slow
def test_dataloader_spawn_workers(cache_env):
    """With a spawn context the cache travels pickled (no maps) and each worker maps its shards itself."""
    pytest.importorskip("torch")
    from torch.utils.data import DataLoader

    c = PDMSCache(cache_env["ref"])
    c.get(c.tokens[0])
    dl = DataLoader(_DS(c), batch_size=5, num_workers=2, multiprocessing_context="spawn", shuffle=False)
    got = {i: p.numpy() for idx, _, pdms, _ in dl for i, p in zip(idx.tolist(), pdms)}
    assert len(got) == 10
    np.testing.assert_array_equal(got[7], c.get(c.tokens[7])["pdms"].astype(np.float32))
