"""The set-bit count of the ego-area bitmasks: numpy 2's np.bitwise_count, and the byte-table path for numpy 1.x
(NAVSIM v1.1's environment pins numpy 1.23), which must give the same counts."""

import numpy as np
import pytest

from navsim_drivedpo.scoring import ego_areas


def _reference(x: np.ndarray) -> np.ndarray:
    return np.array([sum(bin(int(w)).count("1") for w in row) for row in x.reshape(-1, x.shape[-1])]).reshape(
        x.shape[:-1]
    )


@pytest.mark.parametrize("numpy1", [False, True])
def test_popcount_matches_bit_by_bit_count(monkeypatch, numpy1):
    if numpy1 and hasattr(np, "bitwise_count"):
        monkeypatch.delattr(np, "bitwise_count")
    if not numpy1 and not hasattr(np, "bitwise_count"):
        pytest.skip("numpy < 2 has no bitwise_count")
    rng = np.random.default_rng(0)
    x = rng.integers(0, 2**63, size=(6, 4, 3), dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    x[0, 0] = np.uint64(2**64 - 1)  # all 64 bits
    x[1, 1] = 0
    got = ego_areas._popcount(x)
    assert got.dtype == np.int64 and got.shape == (6, 4)
    np.testing.assert_array_equal(got, _reference(x))
    strided = x[:, :, ::2]  # a non-contiguous view
    np.testing.assert_array_equal(ego_areas._popcount(strided), _reference(strided))
    assert ego_areas._popcount(np.zeros((3, 0), dtype=np.uint64)).tolist() == [0, 0, 0]
