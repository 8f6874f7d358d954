"""Helpers shared by the cache tests (importable as a plain module from tests/caches)."""

import os

import numpy as np

from fault_injection import FAKE  # noqa: F401  (the fake scorer by name, tests/fault_injection.py)


def make_anchors(n: int = 48, poses: int = 40, seed: int = 0) -> np.ndarray:
    """A small synthetic vocabulary: arcs at various speeds and curvatures, (n, poses, 3) ego frame."""
    rng = np.random.default_rng(seed)
    dt = 4.0 / poses
    t = dt * np.arange(1, poses + 1)
    v = rng.uniform(0.0, 15.0, n)[:, None]
    k = rng.uniform(-0.05, 0.05, n)[:, None]
    s = v * t
    h = k * s
    x = np.where(np.abs(k) > 1e-6, np.sin(h) / np.where(k == 0, 1, k), s)
    y = np.where(np.abs(k) > 1e-6, (1 - np.cos(h)) / np.where(k == 0, 1, k), 0.0)
    return np.stack([x, y, h], -1).astype(np.float32)


def dir_bytes(d):
    """{relative path: bytes} of every file under d."""
    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            p = os.path.join(root, f)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, d)] = fh.read()
    return out


def assert_same_dir(a, b):
    da, db = dir_bytes(a), dir_bytes(b)
    assert sorted(da) == sorted(db), f"file sets differ: {sorted(set(da) ^ set(db))}"
    diff = [k for k in da if da[k] != db[k]]
    assert not diff, f"files differ: {diff}"
