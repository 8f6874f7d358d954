"""Read a per-anchor PDMS cache for training and DPO: O(1) per token, shards memory-mapped lazily per process.

>>> cache = PDMSCache("caches/navtrain_8192")
>>> s = cache.get(token)          # dict of (N,) float64 arrays: nc, dac, ddc, ep, ttc, c, pdms
>>> token in cache, len(cache), cache.vocab_hash

The object is picklable (only paths and the index travel; memory maps are reopened in the receiving process)
and notices a fork (os.getpid changes) and reopens its maps there too, so it can be handed to torch DataLoader
workers with any start method.
"""

from __future__ import annotations

import os
from typing import Any, Dict, Iterable, List, Optional, Tuple

import numpy as np

from ..scoring.metric_sets import SCORE_KEY
from .format import (
    HEADER_NAME,
    INDEX_NAME,
    CacheCorruptError,
    CacheError,
    check_header,
    check_index,
    index_problems,
    scene_hash_problems,
    read_json,
    sha256_file,
    split_row,
)
from .packing import header_metric_set, packing_for


class PDMSCache:
    """A read-only view of a cache directory, checked as it is read.

    cache_dir: a directory written by ``drivedpo cache build`` / ``import-gtrs``.
    check_sha256: hash each shard once when it is first mapped, against ``index.json`` (on by default: a
        tampered or corrupt shard is refused with :class:`CacheCorruptError`, never read; ~3 MB per shard).
    allow_incomplete: open a cache whose build has not finished (only recorded shards are visible).

    Opening also refuses an index that is structurally wrong (``format.index_problems``: rows out of token
    order, a token in two shards, shards off the plan, ...), which would make rows answer for the wrong token.
    Consumers that train on the scores open caches with :func:`open_verified` (scorer version, vocabulary,
    scene hashes too).
    """

    def __init__(self, cache_dir: str, check_sha256: bool = True, allow_incomplete: bool = False):
        self.dir = os.path.abspath(cache_dir)
        self.check_sha256 = check_sha256
        hp = os.path.join(self.dir, HEADER_NAME)
        ip = os.path.join(self.dir, INDEX_NAME)
        if not os.path.isdir(self.dir):
            raise CacheError(f"{cache_dir}: PDMS cache directory not found")
        self.header = read_json(hp, "cache header")
        check_header(self.header, hp)
        index = read_json(ip, "cache index")
        check_index(index, ip)
        if not index.get("complete") and not allow_incomplete:
            raise CacheError(
                f"{self.dir}: the cache build has not finished ({len(index['shards'])} of "
                f"{index.get('num_shards')} shards recorded); resume it with 'drivedpo cache build' "
                f"or open with allow_incomplete=True"
            )
        problems = index_problems(self.header, index, ip, allow_incomplete=allow_incomplete)
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise CacheCorruptError(
                f"{problems[0]}{more}: the index does not describe this cache; run 'drivedpo cache verify {self.dir}'"
            )
        self.index = index
        #: how rows are packed: the header's metric set (v1.1 unless the header says ``metric_set: "v2"``)
        self.packing = packing_for(header_metric_set(self.header))
        self.num_anchors: int = int(self.header["num_anchors"])
        self.row_bytes = 3 * self.num_anchors
        self._shards: List[Dict[str, Any]] = sorted(index["shards"], key=lambda s: int(s["id"]))
        self._where: Dict[str, Tuple[int, int]] = {}
        self.failed: Dict[str, str] = {}
        for k, s in enumerate(self._shards):
            for r, t in enumerate(s["tokens"]):
                self._where[t] = (k, r)
            self.failed.update(s["failed"])
        self._tokens = sorted(self._where)
        self._maps: Dict[int, np.ndarray] = {}
        self._pid = os.getpid()

    # --------------------------------------------------------------------------------- header facts
    @property
    def vocab_hash(self) -> str:
        """sha256 of the anchor vocabulary the cache was built for (see ``format.vocab_hash``)."""
        return self.header["anchors"]["sha256"]

    @property
    def vocab_shape(self) -> Tuple[int, ...]:
        return tuple(self.header["anchors"]["shape"])

    @property
    def interval_s(self) -> float:
        return float(self.header["anchors"]["interval_s"])

    @property
    def scorer_version(self) -> str:
        return self.header["scorer_version"]

    @property
    def metric_set(self) -> str:
        """``"v1.1"`` (PDMS sub-scores) or ``"v2"`` (EPDMS one-stage sub-scores), from the header."""
        return self.packing.metric_set.name

    @property
    def metrics(self) -> Tuple[str, ...]:
        """The sub-score names of :meth:`get` (besides the score keys), in storage order."""
        return self.packing.metrics

    @property
    def tokens(self) -> List[str]:
        """Sorted tokens that have scores (failed scenes excluded; see ``failed``)."""
        return list(self._tokens)

    def __len__(self) -> int:
        return len(self._where)

    def __contains__(self, token: object) -> bool:
        return token in self._where

    def __iter__(self):
        return iter(self._tokens)

    def __repr__(self) -> str:
        return (
            f"PDMSCache({self.dir!r}, {len(self)} scenes x {self.num_anchors} anchors, scorer {self.scorer_version!r})"
        )

    # --------------------------------------------------------------------------------- pickling / fork
    def __getstate__(self) -> Dict[str, Any]:
        st = dict(self.__dict__)
        st["_maps"] = {}
        return st

    def __setstate__(self, st: Dict[str, Any]) -> None:
        self.__dict__.update(st)
        self._maps = {}
        self._pid = os.getpid()

    def close(self) -> None:
        """Drop the memory maps (they are reopened on the next access)."""
        self._maps = {}

    def _map(self, k: int) -> np.ndarray:
        if self._pid != os.getpid():  # forked: never share maps across processes
            self._maps = {}
            self._pid = os.getpid()
        m = self._maps.get(k)
        if m is not None:
            return m
        s = self._shards[k]
        path = os.path.join(self.dir, s["file"])
        want = len(s["tokens"]) * self.row_bytes
        try:
            size = os.path.getsize(path)
        except OSError:
            raise CacheCorruptError(
                f"{path}: shard file missing (cache {self.dir}); run 'drivedpo cache verify {self.dir}'"
            ) from None
        if size != want or s["bytes"] != want:
            raise CacheCorruptError(
                f"{path}: shard is {size} bytes, the index expects {want} "
                f"({len(s['tokens'])} scenes x {self.row_bytes} bytes): truncated or corrupt; "
                f"rebuild it with 'drivedpo cache build' (resume) after deleting its index entry, or rebuild the cache"
            )
        if self.check_sha256 and sha256_file(path) != s["sha256"]:
            raise CacheCorruptError(f"{path}: shard checksum mismatch (sha256 differs from index.json): corrupt shard")
        if want == 0:
            m = np.zeros((0, self.row_bytes), np.uint8)
        else:
            m = np.memmap(path, dtype=np.uint8, mode="r", shape=(len(s["tokens"]), self.row_bytes))
        self._maps[k] = m
        return m

    # --------------------------------------------------------------------------------- access
    def _locate(self, token: str) -> Tuple[int, int]:
        w = self._where.get(token)
        if w is None:
            if token in self.failed:
                raise KeyError(
                    f"token '{token}' has no scores in PDMS cache {self.dir}: its scoring failed ({self.failed[token]})"
                )
            raise KeyError(f"token '{token}' not in PDMS cache {self.dir} ({len(self)} tokens)")
        return w

    def get_packed(self, token: str) -> Tuple[np.ndarray, np.ndarray]:
        """The raw packed arrays of ``token``: flags uint8 (N,), ep uint16 (N,) (copies, not views of the map)."""
        k, r = self._locate(token)
        row = np.array(self._map(k)[r])
        flags, ep = split_row(row, self.num_anchors)
        bad = self.packing.invalid(flags)
        if bad.any():
            i = int(np.argmax(bad))
            raise CacheCorruptError(
                f"{os.path.join(self.dir, self._shards[k]['file'])}: invalid packed flags 0x{int(flags[i]):02x} "
                f"for token '{token}' anchor {i}: corrupt shard"
            )
        return flags, ep.copy()

    def get(self, token: str, dtype=np.float64) -> Dict[str, np.ndarray]:
        """Sub-scores of all anchors for ``token``: dict nc, dac, ddc, ep, ttc, c, pdms of (N,) ``dtype`` arrays.

        NC, DDC ∈ {0, 0.5, 1}; DAC, TTC, C ∈ {0, 1}; EP ∈ [0, 1] (quantised to 1/65535);
        pdms = NC·DAC·(5·EP + 5·TTC + 2·C)/12. Raises KeyError naming the token and the cache directory.
        A v2 cache (:attr:`metric_set`) gives nc, dac, ddc, tlc, ep, ttc, lk, hc, epdms and ``pdms`` = the EPDMS
        (EP quantised to 1/32767): ``pdms`` is always the score the training targets use.
        """
        flags, ep = self.get_packed(token)
        return self.packing.unpack(flags, ep, dtype)

    def __getitem__(self, token: str) -> Dict[str, np.ndarray]:
        return self.get(token)

    def get_many(self, tokens: Iterable[str], dtype=np.float64) -> Dict[str, np.ndarray]:
        """Stacked sub-scores for a batch of tokens: dict of (B, N) arrays (same keys as :meth:`get`)."""
        packed = [self.get_packed(t) for t in tokens]
        if not packed:
            score_keys = tuple(dict.fromkeys((self.packing.metric_set.score_name, SCORE_KEY)))
            return {k: np.zeros((0, self.num_anchors), dtype) for k in self.packing.metrics + score_keys}
        return self.packing.unpack(np.stack([p[0] for p in packed]), np.stack([p[1] for p in packed]), dtype)

    def iter_shards(self) -> Iterable[Tuple[List[str], np.ndarray, np.ndarray]]:
        """Per recorded shard: (tokens, flags (S, N) uint8, ep (S, N) uint16), streaming (for stats / export)."""
        n = self.num_anchors
        for k, s in enumerate(self._shards):
            m = np.asarray(self._map(k))
            yield list(s["tokens"]), m[:, :n], m[:, n:].copy().view("<u2").reshape(len(s["tokens"]), n)

    def check_vocab(self, anchors: Any, source: Optional[str] = None) -> None:
        """Raise :class:`~.format.CacheVocabularyMismatchError` (a :class:`CacheError` and a
        ``VocabularyMismatchError``, naming both hashes and both files) unless ``anchors`` is the vocabulary of
        this cache.  ``anchors``: a path, an array, an :class:`~.format.Anchors`, or a hash
        (``anchors.vocabulary.vocabulary_hash``; then ``source`` names where it came from)."""
        from .format import CacheVocabularyMismatchError, as_anchors

        if isinstance(anchors, str) and len(anchors) == 64 and not os.path.exists(anchors):
            given, shape = anchors, None
        else:
            a = as_anchors(anchors)
            given, shape, source = a.sha256, list(a.poses.shape), source or a.path
        if given != self.vocab_hash:
            src = f"vocabulary {source or '(given array)'}" + (f" (shape {shape})" if shape else "")
            raise CacheVocabularyMismatchError(
                given,
                src,
                self.vocab_hash,
                f"PDMS cache {os.path.join(self.dir, HEADER_NAME)} (shape {list(self.vocab_shape)})",
                f"{self.dir}: cache was built for a different anchor vocabulary",
            )

    def check_scorer_version(self, current: Optional[str] = None) -> None:
        """Refuse (:class:`CacheError`) scores of an earlier version of this package's PDM scorer: a header
        ``scorer_version`` of the form ``drivedpo-pdms-*`` other than ``current`` (default:
        ``navsim_drivedpo.scoring.SCORER_VERSION``), whose numbers may differ from what the scorer gives now.
        A cache of another scorer (``--scorer MODULE:FUNCTION``, a GTRS import ``external:*``) was asked for by
        name when it was built and is accepted."""
        if current is None and self.metric_set == "v2":
            from ..scoring.v2 import SCORER_VERSION as current  # noqa: N811
        elif current is None:
            from ..scoring import SCORER_VERSION as current  # noqa: N811
        v = str(self.scorer_version)
        if v.startswith(OUR_SCORER_PREFIXES) and v != current:
            raise CacheError(
                f"{os.path.join(self.dir, HEADER_NAME)}: scored by scorer version '{v}', this build's scorer is "
                f"'{current}': the cached scores may differ; rebuild the cache ('drivedpo cache build' into a new "
                "--out)"
            )

    def check_scenes(self, scene_files: Dict[str, str]) -> None:
        """Refuse (:class:`CacheStaleError`) when a scene file changed since its token was scored (``scene_files``:
        token -> path of its ``*.scene.npz`` now; tokens not in the cache are ignored), or when the cache (a
        ``scenes`` source) records no scene hashes (built by an earlier version; a rerun of ``cache build``
        rescores and records them)."""
        from .format import sha256_file

        current = {t: sha256_file(p) for t, p in scene_files.items() if t in self._where}
        problems = scene_hash_problems(self.dir, self.header, self.index, current)
        if problems:
            raise CacheStaleError(f"{self.dir}: " + "; ".join(problems))


#: the ``SCORER_VERSION`` prefix of this package's own PDM scorer (``navsim_drivedpo.scoring``)
OUR_SCORER_PREFIX = "drivedpo-pdms-"
#: this package's scorers: the v1.1 PDMS one and the v2 EPDMS one (``scoring.v2.SCORER_VERSION``)
OUR_SCORER_PREFIXES = (OUR_SCORER_PREFIX, "drivedpo-epdms-")


class CacheStaleError(CacheError):
    """Cached scores no longer describe the scenes (a scene file changed under the same token since it was scored,
    or the cache records no scene hashes): rerun ``drivedpo cache build``."""


def scene_files_by_token(files: Iterable[str]) -> Dict[str, str]:
    """token -> path for ``*.scene.npz`` paths (the token is the file name stem, as ``cache build`` takes it)."""
    from ..scenes.io import SCENE_SUFFIX

    return {os.path.basename(p)[: -len(SCENE_SUFFIX)]: p for p in files if p.endswith(SCENE_SUFFIX)}


def open_verified(
    cache_dir: str,
    anchors: Any = None,
    vocab_source: Optional[str] = None,
    scene_files: Optional[Iterable[str]] = None,
    allow_incomplete: bool = False,
) -> PDMSCache:
    """A :class:`PDMSCache` for consumers that use the scores (training targets, DPO pairs, ablations): shard
    checksums on first read and a checked index (as every ``PDMSCache``), the scorer version
    (:meth:`PDMSCache.check_scorer_version`), the vocabulary identity when ``anchors`` is given (a path, array,
    ``Anchors`` or hash; :meth:`PDMSCache.check_vocab`) and, when ``scene_files`` (``*.scene.npz`` paths) are
    given, that none changed since it was scored (:meth:`PDMSCache.check_scenes`)."""
    c = PDMSCache(cache_dir, check_sha256=True, allow_incomplete=allow_incomplete)
    c.check_scorer_version()
    if anchors is not None:
        c.check_vocab(anchors, vocab_source)
    if scene_files is not None:
        c.check_scenes(scene_files_by_token(scene_files))
    return c
