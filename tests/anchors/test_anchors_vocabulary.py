"""Vocabulary loading / validation, sampling helpers, resampling, the shipped default."""

import json
import os

import numpy as np
import pytest

from navsim_drivedpo.anchors import (
    VocabularyError,
    default_vocabulary_path,
    file_sha256,
    interval_of,
    load_vocabulary,
    resample_poses,
    resolve_vocabulary_path,
    sampling_of,
    to_2hz,
)
from navsim_drivedpo.anchors.build import sidecar_path
from navsim_drivedpo.anchors.vocabulary import hash_matches, vocabulary_hash


def _arcs(n, t, dt):
    rng = np.random.default_rng(0)
    v = rng.uniform(0, 15, (n, 1))
    w = rng.uniform(-0.4, 0.4, (n, 1))
    tt = np.arange(1, t + 1) * dt
    h = w * tt
    return np.stack([v * tt * np.cos(h / 2), v * tt * np.sin(h / 2), h], -1)


def test_load_both_samplings(tmp_path):
    for t, dt in ((40, 0.1), (8, 0.5)):
        p = tmp_path / f"v{t}.npy"
        np.save(p, _arcs(5, t, dt).astype(np.float32))
        v = load_vocabulary(str(p))
        assert v.shape == (5, t, 3) and v.dtype == np.float64
        assert interval_of(v) == dt
        s = sampling_of(v)
        assert s.num_poses == t and abs(s.interval_length - dt) < 1e-12
    v40 = load_vocabulary(str(tmp_path / "v40.npy"))
    np.testing.assert_array_equal(to_2hz(v40), v40[:, [4, 9, 14, 19, 24, 29, 34, 39]])
    v8 = load_vocabulary(str(tmp_path / "v8.npy"))
    assert to_2hz(v8) is v8 or np.array_equal(to_2hz(v8), v8)
    np.savez(tmp_path / "v.npz", anchors=v8)
    np.testing.assert_array_equal(load_vocabulary(str(tmp_path / "v.npz")), v8)


@pytest.mark.parametrize(
    "arr, field, words",
    [
        (np.zeros((4, 40, 2)), "array", "shape"),
        (np.zeros((4, 7, 3)), "array", "7 poses"),
        (np.zeros((0, 8, 3)), "array", "no anchors"),
        (np.zeros((40, 3)), "array", "shape"),
        (np.array([[[0.0, np.nan, 0.0]] * 8]), "array", "non-finite"),
        (np.array([[["a", "b", "c"]] * 8]), "array", "numeric"),
    ],
)
def test_validation_errors_name_file_and_field(tmp_path, arr, field, words):
    p = tmp_path / "bad.npy"
    np.save(p, arr)
    with pytest.raises(VocabularyError) as e:
        load_vocabulary(str(p))
    msg = str(e.value)
    assert str(p) in msg and f"field '{field}'" in msg and words in msg


def test_unreadable_and_missing_files(tmp_path):
    p = tmp_path / "obj.npy"
    np.save(p, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(VocabularyError, match="obj.npy"):
        load_vocabulary(str(p))
    with pytest.raises(FileNotFoundError, match="nope.npy"):
        load_vocabulary(str(tmp_path / "nope.npy"))
    (tmp_path / "junk.npy").write_bytes(b"not an npy")
    with pytest.raises(VocabularyError, match="junk.npy"):
        load_vocabulary(str(tmp_path / "junk.npy"))


def test_resample_roundtrip_and_heading_unwrap():
    v40 = _arcs(6, 40, 0.1)
    v8 = resample_poses(v40, 0.1, 8, 0.5)
    np.testing.assert_allclose(v8, v40[:, 4::5], atol=1e-12)
    back = resample_poses(v8, 0.5, 40, 0.1)
    np.testing.assert_allclose(back[:, 4::5], v8, atol=1e-12)
    # halfway between two poses whose headings straddle +-pi: the short way round
    poses = np.array([[1.0, 0.0, 3.1], [2.0, 0.0, -3.1]])
    mid = resample_poses(poses, 1.0, 4, 0.5)
    assert abs(abs(mid[2, 2]) - np.pi) < 1e-9  # t = 1.5 s: between 3.1 and 3.1832 (unwrapped) -> ~pi
    with pytest.raises(ValueError, match="horizon"):
        resample_poses(v8, 0.5, 50, 0.1)  # 5 s from 4 s


def test_shipped_default_vocabulary():
    p = default_vocabulary_path()
    assert os.path.basename(p) == "drivedpo_synthetic_256.npy"
    assert resolve_vocabulary_path(None) == p
    # a relative path is the working directory's (no fallback onto the package data)
    assert resolve_vocabulary_path("anchors/drivedpo_synthetic_256.npy") == "anchors/drivedpo_synthetic_256.npy"
    assert os.path.dirname(p).endswith(os.path.join("navsim_drivedpo", "anchors", "data"))
    v = load_vocabulary(p)
    assert v.shape == (256, 40, 3) and interval_of(v) == 0.1
    assert os.path.getsize(p) < 1 << 20
    meta = json.load(open(sidecar_path(p)))
    assert meta["sha256"] == file_sha256(p)
    assert hash_matches(meta["array_sha256"], v) and meta["array_sha256"] == vocabulary_hash(v)
    assert meta["seed"] == 0 and meta["n"] == 256 and meta["data"]["suite"]["seed"] == 12345
    assert meta["command"].startswith("drivedpo anchors build --scenes")
    assert np.abs(v[:, 0, :2]).max() < 3.0  # first pose 0.1 s after the rear axle
