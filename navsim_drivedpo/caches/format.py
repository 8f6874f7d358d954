"""On-disk format of the per-anchor PDMS cache (``drivedpo-pdms-cache``, version 1). Layout: docs/cache_format.md.

A cache directory holds::

    header.json            format name + version, anchor-vocabulary hash, scorer version, metric layout, plan
    index.json             shards recorded as complete: tokens (row order), byte size, sha256, failed scenes
    shards/shard-00000.bin raw rows, one per scene, np.memmap-able (no pickle anywhere)

One row = the sub-scores of all N anchors of one scene, ``3·N`` bytes:

* bytes ``[0, N)``: one uint8 of packed flags per anchor (bits 0-1 NC code, 2-3 DDC code, 4 DAC, 5 TTC, 6 C,
  bit 7 reserved = 0; a code of 0/1/2 means 0/0.5/1),
* bytes ``[N, 3N)``: EP per anchor as little-endian uint16, ``round(EP·65535)``.

PDMS is not stored: ``PDMS = NC·DAC·(5·EP + 5·TTC + 2·C)/12`` (NAVSIM v1.1, DDC has weight 0), computed from
the stored sub-scores; the EP quantisation changes it by at most ``5/12 · 0.5/65535 ≈ 3.2e-6``.

That is the v1.1 packing, the default. A cache of NAVSIM v2 one-stage sub-scores (``metric_set: "v2"`` in the
header; NC, DAC, DDC, TLC, EP, TTC, LK, HC and the EPDMS) has the same 3-byte rows with v2's bit assignment:
``packing.py`` (``PACKING_V2``), docs/cache_format.md.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from typing import Any, Dict, Iterable, List, Optional, Tuple

import numpy as np

from ..anchors.vocabulary import VOCABULARY_HASH_DEFINITION, VocabularyError, validate_vocabulary, vocabulary_hash
from ..common.atomic import TMP_PREFIX, atomic_write_bytes, fsync_dir  # noqa: F401  (re-exported)
from ..common.errors import VocabularyMismatchError
from ..scoring.metric_sets import TAU, V1_1
from .packing import PACKING_V1_1, SNAP_TOL, Packing, PackError, header_metric_set, packing_for  # noqa: F401

FORMAT_NAME = "drivedpo-pdms-cache"
INDEX_FORMAT_NAME = "drivedpo-pdms-cache-index"
FORMAT_VERSION = 1
HEADER_NAME = "header.json"
INDEX_NAME = "index.json"
SHARD_DIR = "shards"
LOCK_NAME = ".lock"  # advisory lock held by a writer (flock); empty file
DEFAULT_SHARD_SIZE = 128
BYTES_PER_ANCHOR = 3
EP_SCALE = 65535
PDMS_TAU = TAU  # scoring.metric_sets
PDMS_FORMULA = V1_1.formula
#: bound on |PDMS(quantised EP) - PDMS(EP)|: 5/12 of half an EP quantum
PDMS_QUANT_BOUND = PACKING_V1_1.score_bound
#: the bound the cache promises (issue 5); PDMS_QUANT_BOUND is far below it
PDMS_MAX_ERROR = 1e-3

#: our metric names, in storage/report order; NAVSIM v1.1 PDMResults / GTRS pickle names (scoring.metric_sets).
#: These module constants describe the v1.1 packing (every cache without a ``metric_set`` header field); the
#: packing of each metric set is a :class:`~.packing.Packing` (``packing_for(name)``, v2 there).
METRICS = V1_1.names
NAVSIM_METRIC_NAMES = V1_1.navsim_names
#: allowed values of the discrete metrics
DISCRETE_VALUES = dict(PACKING_V1_1.discrete_values)
#: bit offset and width of each discrete metric in the flags byte
FLAG_BITS = dict(PACKING_V1_1.flag_bits)
RESERVED_MASK = PACKING_V1_1.reserved_mask

#: written into header.json; a reader refuses a cache whose layout differs from its metric set's
LAYOUT: Dict[str, Any] = PACKING_V1_1.layout()

INTERVALS = {40: 0.1, 8: 0.5}  # poses per anchor -> seconds between poses
#: the largest anchor file read (8192 x 40 x 3 float64 is 7.9 MB)
MAX_ANCHOR_FILE_BYTES = 1 << 30


class CacheError(ValueError):
    """A cache, anchor or score file is unusable (wrong format, mismatch, missing); the message names the file."""


class CacheCorruptError(CacheError):
    """A shard is truncated or its bytes are not a valid packing (detected by the loader or by verify)."""


class CacheVocabularyMismatchError(VocabularyMismatchError, CacheError):
    """A cache built for another anchor vocabulary than the one it is used with (both hashes and sources named)."""


# --------------------------------------------------------------------------------------------- anchors
@dataclass(frozen=True)
class Anchors:
    """An anchor vocabulary. ``poses``: (N, T, 3) float64, ego frame (x [m], y [m], heading [rad]) at
    t = interval_s, 2·interval_s, …, 4.0 s (T = 40 at 0.1 s or T = 8 at 0.5 s)."""

    poses: np.ndarray
    interval_s: float
    sha256: str
    path: Optional[str] = None

    @property
    def num(self) -> int:
        return int(self.poses.shape[0])


#: the header's anchor hash: THE vocabulary identity (``anchors.vocabulary.vocabulary_hash``, same function)
vocab_hash = vocabulary_hash


def check_anchor_array(poses: Any, where: str = "anchors") -> Anchors:
    """Validate an in-memory vocabulary (shape (N, 40|8, 3), real, finite) and wrap it as :class:`Anchors`.

    The validation is ``anchors.vocabulary.validate_vocabulary``'s (the one validator); its error is reported
    as a :class:`CacheError` naming ``where``."""
    try:
        a = validate_vocabulary(poses, None if where == "anchors" else where, "array")
    except VocabularyError as e:
        raise CacheError(f"{where}: anchor vocabulary: {e.reason}" if e.path is None else f"{e}") from None
    a.setflags(write=False)
    return Anchors(a, INTERVALS[a.shape[1]], vocab_hash(a), None if where == "anchors" else where)


def check_cache_vocabulary(cache_dir: str, vocab: Any, vocab_source: Optional[str] = None, what: str = "") -> str:
    """Raise :class:`CacheVocabularyMismatchError` unless the cache in ``cache_dir`` was built for ``vocab``.

    ``vocab``: a hash (str, :func:`vocab_hash`), an :class:`Anchors`, a ``.npy`` path or an array;
    ``vocab_source`` names it in the message (default: the path, or "the given vocabulary").  Reads
    ``header.json`` only (cheap: no index, no shards); returns the cache's hash."""
    hp = os.path.join(cache_dir, HEADER_NAME)
    header = read_json(hp, "cache header")
    check_header(header, hp)
    if isinstance(vocab, str) and not os.path.exists(vocab) and len(vocab) == 64:
        given = vocab
    else:
        a = as_anchors(vocab)
        given = a.sha256
        vocab_source = vocab_source or a.path
    cached = str(header["anchors"]["sha256"])
    if given != cached:
        raise CacheVocabularyMismatchError(
            given,
            f"vocabulary {vocab_source or '(given array)'}",
            cached,
            f"PDMS cache {hp} (shape {header['anchors'].get('shape')})",
            what or "cache was built for a different anchor vocabulary",
        )
    return cached


def load_anchors(path: str) -> Anchors:
    """Read and validate an anchor ``.npy`` (no pickle). Errors name the file."""
    from ..common.bounded_io import load_npy

    if not os.path.isfile(path):
        raise CacheError(f"{path}: anchor vocabulary file not found")
    a = load_npy(
        path, MAX_ANCHOR_FILE_BYTES, lambda r: CacheError(f"{path}: not a readable .npy anchor vocabulary ({r})")
    )
    if not isinstance(a, np.ndarray):
        raise CacheError(f"{path}: expected a single .npy array, got an archive")
    return check_anchor_array(a, path)


def as_anchors(anchors: Any) -> Anchors:
    """Accept an :class:`Anchors`, a path to a ``.npy`` or an array."""
    if isinstance(anchors, Anchors):
        return anchors
    if isinstance(anchors, (str, os.PathLike)):
        return load_anchors(os.fspath(anchors))
    return check_anchor_array(anchors)


# --------------------------------------------------------------------------------------------- packing
def pack_scores(scores: Any, n: Optional[int] = None, metric_set: Any = None) -> bytes:
    """Pack the sub-scores of N anchors into one ``3·N``-byte row (:meth:`.packing.Packing.pack`).

    scores: an object with attributes (or a dict with keys) of the metric set's names, each (N,) numeric (v1.1, the
    default: nc, dac, ddc, ep, ttc, c). Discrete metrics must lie within 1e-6 of their value sets; EP within
    [-1e-6, 1 + 1e-6] (clipped to [0, 1]). Raises :class:`PackError` naming the metric, the anchor and the value.
    """
    return packing_for(metric_set).pack(scores, n)


def split_row(row: np.ndarray, n: int) -> Tuple[np.ndarray, np.ndarray]:
    """(flags uint8 (N,), EP word uint16 (N,)) views of one packed row (uint8 (3N,)); the same for every set."""
    return Packing.split(row, n)


def invalid_flags(flags: np.ndarray, metric_set: Any = None) -> np.ndarray:
    """Boolean mask of flag bytes that no valid packing produces (reserved bit set or a 2-bit code of 3)."""
    return packing_for(metric_set).invalid(flags)


def unpack_flags(
    flags: np.ndarray, ep_q: np.ndarray, dtype=np.float64, metric_set: Any = None
) -> Dict[str, np.ndarray]:
    """Decode packed arrays (any shape, same for both) into the metric set's sub-scores and score (v1.1: nc, dac,
    ddc, ep, ttc, c and pdms) as ``dtype`` arrays."""
    return packing_for(metric_set).unpack(flags, ep_q, dtype)


def pdms(nc, dac, ep, ttc, c):
    """NAVSIM v1.1 PDM score from sub-scores (arrays broadcast): ``scoring.metric_sets.V1_1.score``."""
    return V1_1.score({k: np.asarray(v) for k, v in zip(V1_1.score_inputs, (nc, dac, ep, ttc, c))})


# --------------------------------------------------------------------------------------------- files
# fsync_dir, atomic_write_bytes: re-exported from common.atomic (the one home of atomic writes)


def dumps_json(obj: Any) -> bytes:
    """Deterministic JSON (sorted keys, fixed indentation, trailing newline)."""
    return (json.dumps(obj, sort_keys=True, indent=1, ensure_ascii=True) + "\n").encode("ascii")


#: the largest header / index read (the index of 103k navtrain scenes is ~15 MB)
MAX_JSON_BYTES = 1 << 30


def read_json(path: str, what: str) -> Dict[str, Any]:
    from ..common.bounded_io import read_regular_file

    if not os.path.lexists(path):
        raise CacheError(f"{path}: {what} not found (not a PDMS cache directory, or a build that never started)")
    raw = read_regular_file(path, MAX_JSON_BYTES, lambda reason: CacheError(f"{path}: {what}: {reason}"))
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CacheError(f"{path}: {what} is not valid JSON ({e})") from None
    if not isinstance(obj, dict):
        raise CacheError(f"{path}: {what} must be a JSON object")
    return obj


def sha256_bytes(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def sha256_file(path: str, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            b = fh.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def tokens_hash(tokens: Iterable[str]) -> str:
    """sha256 of the sorted tokens joined by newlines (identifies the scene set a cache was planned for)."""
    return hashlib.sha256("\n".join(sorted(tokens)).encode("utf-8")).hexdigest()


def shard_file(shard_id: int) -> str:
    """Path of shard ``shard_id`` relative to the cache directory."""
    return f"{SHARD_DIR}/shard-{shard_id:05d}.bin"


def plan_shards(tokens: Iterable[str], shard_size: int) -> List[List[str]]:
    """Deterministic shard assignment: tokens sorted, cut into consecutive chunks of ``shard_size``."""
    if shard_size < 1:
        raise CacheError(f"shard size must be >= 1, got {shard_size}")
    t = sorted(tokens)
    return [t[i : i + shard_size] for i in range(0, len(t), shard_size)]


def make_header(
    anchors: Anchors, scorer_version: str, tokens: List[str], shard_size: int, source_kind: str, metric_set: Any = None
) -> Dict[str, Any]:
    """The header of a cache planned for ``tokens`` (no paths, times or worker counts: it is reproducible).

    metric_set: ``v1.1`` (default; the header is exactly the one every earlier cache has, with no ``metric_set``
    field) or ``v2`` (adds ``metric_set: "v2"`` and v2's metric names and layout)."""
    packing = packing_for(metric_set)
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "anchors": {
            "sha256": anchors.sha256,
            "shape": [int(s) for s in anchors.poses.shape],
            "interval_s": anchors.interval_s,
            "hash": VOCABULARY_HASH_DEFINITION,
        },
        "num_anchors": anchors.num,
        "scorer_version": str(scorer_version),
        "metrics": list(METRICS),
        "navsim_metric_names": dict(NAVSIM_METRIC_NAMES),
        "layout": LAYOUT,
        "plan": {
            "num_scenes": len(tokens),
            "shard_size": int(shard_size),
            "num_shards": (len(tokens) + shard_size - 1) // shard_size,
            "tokens_sha256": tokens_hash(tokens),
            "assignment": "tokens sorted, consecutive chunks of shard_size",
        },
        "source": {"kind": source_kind},
    }
    if packing is not PACKING_V1_1:
        ms = packing.metric_set
        header["metric_set"] = ms.name
        header["metrics"] = list(ms.names)
        header["navsim_metric_names"] = dict(ms.navsim_names)
        header["layout"] = packing.layout()
    return header


def check_header(header: Dict[str, Any], path: str) -> None:
    """Raise :class:`CacheError` unless ``header`` is a version-1 header with this build's layout."""
    if header.get("format") != FORMAT_NAME:
        raise CacheError(f"{path}: not a PDMS cache header (format {header.get('format')!r}, expected '{FORMAT_NAME}')")
    if header.get("version") != FORMAT_VERSION:
        raise CacheError(
            f"{path}: unsupported cache format version {header.get('version')!r} (this build reads {FORMAT_VERSION})"
        )
    for k in ("anchors", "num_anchors", "scorer_version", "layout", "plan"):
        if k not in header:
            raise CacheError(f"{path}: header field '{k}' missing")
    try:
        packing = packing_for(header.get("metric_set"))
    except ValueError as e:
        raise CacheError(f"{path}: header field 'metric_set': {e}") from None
    if json.loads(json.dumps(header["layout"])) != json.loads(json.dumps(packing.layout())):
        raise CacheError(
            f"{path}: header 'layout' differs from this build's {packing.metric_set.name} packing layout (written by "
            "another version?)"
        )
    n = header["num_anchors"]
    if not isinstance(n, int) or n < 1 or header["anchors"].get("shape", [None])[0] != n:
        raise CacheError(
            f"{path}: header 'num_anchors' {n!r} inconsistent with anchors.shape {header['anchors'].get('shape')}"
        )
    for k in ("num_scenes", "shard_size", "num_shards", "tokens_sha256"):
        if k not in header["plan"]:
            raise CacheError(f"{path}: header field 'plan.{k}' missing")


def empty_index(header: Dict[str, Any]) -> Dict[str, Any]:
    return {
        "format": INDEX_FORMAT_NAME,
        "version": FORMAT_VERSION,
        "num_shards": header["plan"]["num_shards"],
        "complete": header["plan"]["num_shards"] == 0,
        "shards": [],
    }


def check_index(index: Dict[str, Any], path: str) -> None:
    if index.get("format") != INDEX_FORMAT_NAME or index.get("version") != FORMAT_VERSION:
        raise CacheError(
            f"{path}: not a version-{FORMAT_VERSION} PDMS cache index (format {index.get('format')!r}, version "
            f"{index.get('version')!r})"
        )
    if not isinstance(index.get("shards"), list):
        raise CacheError(f"{path}: index field 'shards' missing or not a list")
    for i, s in enumerate(index["shards"]):
        if not isinstance(s, dict) or not all(k in s for k in ("id", "file", "tokens", "bytes", "sha256", "failed")):
            raise CacheError(f"{path}: index entry shards[{i}] lacks one of id, file, tokens, bytes, sha256, failed")
        if not isinstance(s["tokens"], list) or not isinstance(s["failed"], dict):
            raise CacheError(f"{path}: index entry shards[{i}]: 'tokens' must be a list and 'failed' an object")
        hashes = s.get(SCENE_HASHES)
        if hashes is not None:
            planned = set(s["tokens"]) | set(s["failed"])
            if not isinstance(hashes, dict) or set(hashes) != planned:
                raise CacheError(
                    f"{path}: index entry shards[{i}]: '{SCENE_HASHES}' must map every token of the shard to a hash"
                )


#: the shard-entry field recording, per planned token, the sha256 of the scene file it was scored on
#: (``scenes`` sources; absent for NAVSIM metric caches and GTRS imports, and in caches built before it existed)
SCENE_HASHES = "scene_sha256"


def index_problems(
    header: Dict[str, Any], index: Dict[str, Any], path: str, allow_incomplete: bool = False
) -> List[str]:
    """What is structurally wrong with ``index`` (already :func:`check_index`-ed) against ``header``: shard ids
    outside the plan or recorded twice, file names, rows out of token order, a token in two shards, shards that
    are not the plan's consecutive chunks of the sorted tokens, and (a complete cache) the recorded scenes not
    hashing to the planned set or ``complete`` wrong. No file is read. Used by ``PDMSCache`` when it opens a
    cache (so a tampered index is refused, not read at the wrong rows) and by ``cache verify``."""
    problems: List[str] = []
    plan = header["plan"]
    if index.get("num_shards") != plan["num_shards"]:
        problems.append(f"{path}: num_shards {index.get('num_shards')} != header plan.num_shards {plan['num_shards']}")
    seen: Dict[str, int] = {}
    recorded = set()
    chunks: Dict[int, List[str]] = {}
    for e in index["shards"]:
        sid = e["id"]
        if isinstance(sid, bool) or not isinstance(sid, int) or not 0 <= sid < plan["num_shards"]:
            problems.append(f"{path}: shard id {sid!r} outside 0..{plan['num_shards'] - 1}")
            continue
        if sid in recorded:
            problems.append(f"{path}: shard {sid} recorded twice")
        recorded.add(sid)
        if e["file"] != shard_file(sid):
            problems.append(f"{path}: shard {sid} file '{e['file']}' (expected '{shard_file(sid)}')")
        chunk = sorted(list(e["tokens"]) + list(e["failed"]))
        chunks[sid] = chunk
        if list(e["tokens"]) != sorted(e["tokens"]):
            problems.append(f"{path}: shard {sid} rows are not in token order")
        for t in chunk:
            if t in seen:
                problems.append(f"{path}: token '{t}' in shards {seen[t]} and {sid}")
            seen[t] = sid
    ss = plan["shard_size"]
    for sid, chunk in sorted(chunks.items()):
        last = sid == plan["num_shards"] - 1
        if len(chunk) != ss and not (last and 0 < len(chunk) <= ss):
            problems.append(f"{path}: shard {sid} holds {len(chunk)} scenes, the plan puts {ss} per shard")
    ordered = [t for sid in sorted(chunks) for t in chunks[sid]]
    if ordered != sorted(ordered):
        problems.append(f"{path}: shards are not consecutive chunks of the sorted token list")
    missing = sorted(set(range(plan["num_shards"])) - recorded)
    if missing:
        if not allow_incomplete:
            problems.append(
                f"incomplete: {len(missing)} of {plan['num_shards']} shards not recorded (e.g. {missing[:5]}); "
                "resume the build"
            )
    elif len(ordered) != plan["num_scenes"] or tokens_hash(ordered) != plan["tokens_sha256"]:
        problems.append(
            f"{path}: recorded scenes ({len(ordered)}) do not match the planned scene set ({plan['num_scenes']} "
            "scenes, token hash)"
        )
    if bool(index.get("complete")) != (not missing):
        problems.append(f"{path}: 'complete' is {index.get('complete')} but {len(missing)} shards are missing")
    return problems


def recorded_scene_hashes(index: Dict[str, Any]) -> Tuple[Dict[str, str], List[int]]:
    """(token -> scene sha256 recorded when it was scored, ids of shards that record none)."""
    out: Dict[str, str] = {}
    without: List[int] = []
    for e in index["shards"]:
        h = e.get(SCENE_HASHES)
        if h is None:
            without.append(e["id"])
        else:
            out.update(h)
    return out, without


def scene_hash_problems(
    cache_dir: str, header: Dict[str, Any], index: Dict[str, Any], current: Dict[str, str]
) -> List[str]:
    """Scenes whose file changed since they were scored (``current``: token -> sha256 of the scene file now).
    A cache of a ``scenes`` source whose shards record no scene hashes (built before they were recorded) is one
    problem with the remedy: rerun ``cache build``, which rescores those shards and records them. Other sources
    (NAVSIM metric cache, GTRS import) record no scene hashes: nothing to compare."""
    if header.get("source", {}).get("kind") != "scenes" or not current:
        return []
    problems: List[str] = []
    recorded, without = recorded_scene_hashes(index)
    if without:
        problems.append(
            f"{os.path.join(cache_dir, INDEX_NAME)}: {len(without)} shard(s) record no scene hashes (built by an "
            f"earlier version): rerun 'drivedpo cache build' on this cache to rescore them and record the hashes"
        )
    changed = sorted(t for t, h in current.items() if t in recorded and recorded[t] != h)
    if changed:
        t = changed[0]
        problems.append(
            f"{len(changed)} scene(s) changed since they were scored (e.g. '{t}': scene file sha256 "
            f"{current[t][:16]}…, scored on {recorded[t][:16]}…): rerun 'drivedpo cache build' to rescore them"
        )
    return problems
