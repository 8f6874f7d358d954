"""Anchor vocabularies: loading, validation, sampling, identity.

A vocabulary is an array ``(N, T, 3)`` of N candidate ego trajectories, each T poses
(x [m], y [m], heading [rad]) of the rear axle in the current ego frame (x forward, y left);
pose k is at t = (k + 1) * interval.  Two samplings are accepted, both covering 4 s:

* ``(N, 40, 3)`` at 0.1 s (10 Hz) -- the GTRS / Hydra-MDP layout (``navtrain_vocab_8192.npy``) and
  what ``drivedpo anchors build`` writes;
* ``(N, 8, 3)`` at 0.5 s (2 Hz) -- NAVSIM v1.1's default ``TrajectorySampling``.

:func:`to_2hz` takes poses 4, 9, ..., 39 of a 10 Hz vocabulary (t = 0.5 ... 4.0 s).

Identity -- ONE definition, :func:`vocabulary_hash` (:data:`VOCABULARY_HASH_DEFINITION`): sha256 of the ASCII
shape ``"N,T,3;"`` followed by the array's little-endian float64 C-order bytes.  It hashes the *array*, so a
vocabulary keeps its identity whatever file it is stored in (a float32 ``.npy`` and its float64 copy agree).  It
is the PDMS cache header's ``anchors.sha256`` (``caches.format.vocab_hash`` is this function), the checkpoint's
``vocabulary_sha256``, the trainer state's ``vocabulary_sha256`` and the sidecar's ``array_sha256``; every
consumer compares with :func:`check_vocabulary_hash`, which raises
:class:`~navsim_drivedpo.common.errors.VocabularyMismatchError` naming both hashes and both sources.

:func:`hash_matches` compares a recorded hash with a vocabulary.  :func:`file_sha256` hashes a file's bytes (the
sidecar records both).
"""

from __future__ import annotations

import hashlib
import os
from typing import Dict, Optional, Union

import numpy as np

from ..common.errors import VocabularyMismatchError

__all__ = [
    "VocabularyError",
    "SAMPLINGS",
    "DEFAULT_VOCABULARY_NAME",
    "validate_vocabulary",
    "load_vocabulary",
    "save_vocabulary",
    "interval_of",
    "sampling_of",
    "to_2hz",
    "vocabulary_hash",
    "hash_matches",
    "check_vocabulary_hash",
    "VOCABULARY_HASH_DEFINITION",
    "VocabularyMismatchError",
    "file_sha256",
    "shipped_vocabulary_path",
    "default_vocabulary_path",
    "resolve_vocabulary_path",
]

#: accepted pose counts -> interval [s]
SAMPLINGS: Dict[int, float] = {40: 0.1, 8: 0.5}

#: the vocabulary shipped inside the package, ``navsim_drivedpo/anchors/data/`` (see the README there)
DEFAULT_VOCABULARY_NAME = "drivedpo_synthetic_256.npy"


class VocabularyError(ValueError):
    """A vocabulary file or array is malformed: names the file (when there is one), the field and the reason."""

    def __init__(self, path: Optional[str], field: str, reason: str):
        self.path = path
        self.field = field
        self.reason = reason
        where = f"{path}: " if path else "vocabulary: "
        super().__init__(f"{where}field '{field}': {reason}")


def validate_vocabulary(vocab, path: Optional[str] = None, field: str = "array") -> np.ndarray:
    """Check ``vocab`` and return it as a C-contiguous float64 ``(N, T, 3)`` array.

    Raises :class:`VocabularyError` (naming ``path`` and ``field``) for a non-numeric dtype, a shape other
    than ``(N, 40, 3)`` / ``(N, 8, 3)`` with N >= 1, or non-finite values.  The one validator: the cache's
    ``caches.format.check_anchor_array`` calls it too (and reports its message as a ``CacheError``).
    """
    arr = np.asarray(vocab)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise VocabularyError(path, field, f"expected a numeric array, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise VocabularyError(path, field, f"expected shape (N, T, 3) with (x, y, heading) poses, got {arr.shape}")
    if arr.shape[0] < 1:
        raise VocabularyError(path, field, "holds no anchors (N = 0)")
    if arr.shape[1] not in SAMPLINGS:
        raise VocabularyError(
            path,
            field,
            f"shape {arr.shape} has {arr.shape[1]} poses per anchor; expected 40 (4 s at 0.1 s) or 8 (4 s at 0.5 s)",
        )
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        n, t, c = np.argwhere(bad)[0]
        raise VocabularyError(
            path,
            field,
            f"{int(bad.sum())} non-finite values (NaN/inf; first at index ({n}, {t}, {c}): anchor {n}, pose {t}, "
            f"{('x', 'y', 'heading')[c]})",
        )
    return arr


def load_vocabulary(path: Union[str, os.PathLike]) -> np.ndarray:
    """Load a vocabulary ``.npy`` (or an ``.npz`` with one array / an ``anchors`` or ``vocabulary``
    member) without pickle; returns float64 ``(N, T, 3)`` (T = 40 at 0.1 s or 8 at 0.5 s)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: anchor vocabulary file not found")
    try:
        loaded = np.load(path, allow_pickle=False)
    except ValueError as e:  # pickled object arrays, corrupt headers
        raise VocabularyError(path, "array", f"not a plain numeric .npy/.npz ({e})") from None
    except Exception as e:  # noqa: BLE001 - any unreadable file
        raise VocabularyError(path, "array", f"cannot be read as .npy/.npz ({type(e).__name__}: {e})") from None
    field = "array"
    if isinstance(loaded, np.lib.npyio.NpzFile):
        with loaded:
            names = list(loaded.files)
            pick = next((k for k in ("anchors", "vocabulary") if k in names), names[0] if len(names) == 1 else None)
            if pick is None:
                raise VocabularyError(
                    path, "members", f"an .npz vocabulary needs one array or an 'anchors' member, has {names}"
                )
            field = pick
            loaded = loaded[pick]
    return validate_vocabulary(loaded, path, field)


def save_vocabulary(path: Union[str, os.PathLike], vocab, dtype=np.float32) -> str:
    """Write ``vocab`` (validated) to ``path`` (.npy) atomically; returns the file's sha256."""
    from ..common.atomic import atomic_write_with

    path = os.fspath(path)
    arr = validate_vocabulary(vocab).astype(dtype)
    atomic_write_with(path, lambda fh: np.save(fh, arr, allow_pickle=False))
    return file_sha256(path)


def interval_of(vocab) -> float:
    """Seconds between poses: 0.1 for (N, 40, 3), 0.5 for (N, 8, 3)."""
    shape = np.shape(vocab)
    if len(shape) != 3 or shape[1] not in SAMPLINGS:
        raise VocabularyError(None, "shape", f"expected (N, 40, 3) or (N, 8, 3), got {tuple(shape)}")
    return SAMPLINGS[shape[1]]


def sampling_of(vocab):
    """The NAVSIM/nuPlan ``TrajectorySampling`` of a vocabulary (4 s at 0.1 s or at 0.5 s)."""
    from ..common.dataclasses import TrajectorySampling

    t = np.shape(vocab)[1]
    return TrajectorySampling(num_poses=int(t), interval_length=interval_of(vocab))


def to_2hz(vocab) -> np.ndarray:
    """(N, 8, 3) at 0.5 s: poses 4, 9, ..., 39 of a 10 Hz vocabulary, or the 2 Hz vocabulary itself."""
    interval = interval_of(vocab)
    if interval == 0.5:
        return np.asarray(vocab)
    return np.asarray(vocab)[:, 4::5]


#: what :func:`vocabulary_hash` hashes (written next to the hash in cache headers and checkpoints)
VOCABULARY_HASH_DEFINITION = "sha256(ascii 'N,T,3;' + little-endian float64 C-order bytes)"


def vocabulary_hash(poses, interval_s: Optional[float] = None) -> str:
    """The vocabulary identity (hex): sha256 of ``"N,T,3;"`` (ASCII shape) + the little-endian float64 C-order
    bytes of ``poses`` (see :data:`VOCABULARY_HASH_DEFINITION`).

    The interval is not hashed: it is implied by T (40 -> 0.1 s, 8 -> 0.5 s).  ``interval_s``, when given, is
    checked against that (a :class:`VocabularyError` if it disagrees), so a caller holding (poses, interval)
    cannot hash a pair that is not a vocabulary.
    """
    a = np.ascontiguousarray(np.asarray(poses, dtype="<f8"))
    if interval_s is not None:
        t = a.shape[1] if a.ndim == 3 else None
        if t not in SAMPLINGS or abs(float(interval_s) - SAMPLINGS[t]) > 1e-9:
            raise VocabularyError(
                None,
                "interval_s",
                f"{interval_s} s does not match shape {a.shape} (40 poses at 0.1 s or 8 poses at 0.5 s)",
            )
    h = hashlib.sha256(",".join(str(int(s)) for s in a.shape).encode("ascii") + b";")
    h.update(a.tobytes())
    return h.hexdigest()


def hash_matches(recorded: Optional[str], vocab) -> bool:
    """Whether a recorded hash (a checkpoint's ``vocabulary_sha256``, a sidecar's ``array_sha256``) names ``vocab``:
    equal to its :func:`vocabulary_hash`."""
    return bool(recorded) and recorded == vocabulary_hash(vocab)


def check_vocabulary_hash(
    expected_hash: str, expected_source: str, actual_hash: str, actual_source: str, what: str = ""
) -> None:
    """Raise :class:`VocabularyMismatchError` (naming both hashes and sources) unless the two hashes are equal."""
    if expected_hash != actual_hash:
        raise VocabularyMismatchError(expected_hash, expected_source, actual_hash, actual_source, what)


def file_sha256(path: Union[str, os.PathLike]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def shipped_vocabulary_path(name: str = DEFAULT_VOCABULARY_NAME) -> str:
    """Path of a vocabulary shipped as package data (``navsim_drivedpo/anchors/data/<name>``), found with
    :mod:`importlib.resources`, so it works from a checkout, an editable or a regular install alike."""
    from importlib.resources import files

    return str(files(__package__) / "data" / name)


def default_vocabulary_path() -> str:
    """``$DRIVEDPO_VOCABULARY`` if set, else the shipped ``drivedpo_synthetic_256.npy`` (package data)."""
    env = os.environ.get("DRIVEDPO_VOCABULARY")
    if env:
        return env
    return shipped_vocabulary_path()


def resolve_vocabulary_path(path: Optional[Union[str, os.PathLike]]) -> str:
    """``None`` -> :func:`default_vocabulary_path`; any other path as given, ``~`` expanded (relative to the working
    directory; the loader names a missing file)."""
    if path is None or str(path) == "":
        p = default_vocabulary_path()
        if not os.path.isfile(p):
            raise FileNotFoundError(
                f"{p}: default anchor vocabulary not found (set vocabulary_path, or $DRIVEDPO_VOCABULARY, "
                "or build one with 'drivedpo anchors build')"
            )
        return p
    return os.path.expanduser(os.fspath(path))
