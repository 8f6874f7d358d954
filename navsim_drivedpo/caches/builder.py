"""Build a per-anchor PDMS cache: score every anchor of a vocabulary on every scene, pack, shard, index.

Work unit = one scene (a worker loads the scene and scores all N anchors in one scorer call); the parent
process alone writes files. Shard assignment is fixed by the plan (tokens sorted, chunks of ``shard_size``),
so the bytes on disk do not depend on the worker count, on the completion order or on interruptions.

Crash safety: a shard is written to a temporary file, fsynced and ``os.replace``d into place, and only then
recorded in ``index.json`` (itself replaced atomically). A killed build therefore leaves at worst an unrecorded
shard, which the next run rebuilds; shards with failed scenes are retried on every run. See docs/cache_format.md.
"""

from __future__ import annotations

import importlib
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

from ..scoring.metric_sets import SCORE_KEY
from .format import (
    HEADER_NAME,
    INDEX_NAME,
    LOCK_NAME,
    PDMS_MAX_ERROR,
    SHARD_DIR,
    TMP_PREFIX,
    Anchors,
    CacheError,
    DEFAULT_SHARD_SIZE,
    PackError,
    as_anchors,
    atomic_write_bytes,
    check_header,
    check_index,
    dumps_json,
    empty_index,
    make_header,
    plan_shards,
    read_json,
    SCENE_HASHES,
    sha256_bytes,
    sha256_file,
    shard_file,
)

#: the scorer's ``score`` must equal NC·DAC·(5EP+5TTC+2C)/12 within this (else the scene fails: the cache
#: stores sub-scores and derives PDMS, so a scorer whose score disagrees would be silently misrepresented)
SCORE_CONSISTENCY_TOL = 1e-5

# Result of one scene: (token, packed row or None, failure reason or None)
SceneResult = Tuple[str, Optional[bytes], Optional[str]]


# ================================================================================================ scorer
#: the default scorer of the v2 metric set (NAVSIM v2.2 one-stage EPDMS, log replay), by name: worker processes
#: import it (``module:function``)
V2_SCORER = "navsim_drivedpo.scoring.v2:score_candidates_v2"


class FunctionScorer:
    """A plain score function ``fn(metric_scene, candidates (N, T, 3), interval_s) -> result`` as a scorer object
    (``version``, ``metric_set``, called as the function). Picklable when ``fn`` is importable by name."""

    def __init__(self, fn: Callable, version: Optional[str], metric_set: str):
        self.fn, self.version, self.metric_set = fn, version, metric_set

    def __call__(self, scene: Any, candidates: Any, interval_s: float) -> Any:
        return self.fn(scene, candidates, interval_s)

    def __repr__(self) -> str:
        return f"{getattr(self.fn, '__module__', '')}.{getattr(self.fn, '__name__', self.fn)}"


def _function_scorer(fn: Callable, label: str, require_version: bool) -> FunctionScorer:
    """A plain function's scorer: version and metric set from the ``SCORER_VERSION`` / ``METRIC_SET`` the function
    or else its module declares (the documented contract of ``--scorer MODULE:FUNCTION``; no metric set = v1.1)."""
    from ..scoring.metric_sets import get_metric_set

    module = sys.modules.get(getattr(fn, "__module__", "") or "")

    def declared(name: str) -> Any:
        value = getattr(fn, name, None)
        return getattr(module, name, None) if value is None else value

    version = declared("SCORER_VERSION")
    if version is None and require_version:
        raise CacheError(f"{label}: neither the function nor its module defines SCORER_VERSION; pass scorer_version=")
    metric_set = get_metric_set(declared("METRIC_SET")).name
    return FunctionScorer(fn, None if version is None else str(version), metric_set)


def resolve_scorer(spec: Any = None, require_version: bool = True, metric_set: Any = None) -> Any:
    """Turn a scorer spec into a scorer object (``scoring.scorer.Scorer``, or a :class:`FunctionScorer`): called as
    ``scorer(metric_scene, candidates (N, T, 3), interval_s)``, with ``version`` and ``metric_set``.

    spec: None (our scorer of ``metric_set``: ``scoring.pdm_scorer.PDM_SCORER`` for v1.1, ``scoring.v2.EPDM_SCORER``
    for v2, imported lazily), a scorer object, a ``"module:attribute"`` string naming a scorer object or a function,
    or a function ``fn(metric_scene, candidates, interval_s) -> result`` whose result has (N,) float arrays of the
    metric set's names (v1.1: nc, dac, ddc, ep, ttc, c; v2: nc, dac, ddc, tlc, ep, ttc, lk, hc) and optionally
    score; a function's version and metric set are its module's ``SCORER_VERSION`` / ``METRIC_SET``.
    """
    from ..scoring.metric_sets import get_metric_set
    from ..scoring.scorer import Scorer

    if spec is None:
        try:
            wanted = get_metric_set(metric_set).name
        except ValueError as e:
            raise CacheError(f"--metric-set: {e}") from None
        if wanted == "v2":
            from ..scoring.v2 import EPDM_SCORER

            return EPDM_SCORER
        from ..scoring.pdm_scorer import PDM_SCORER

        return PDM_SCORER
    label = f"score function {spec!r}"
    if isinstance(spec, str):
        mod_name, _, attr = spec.partition(":")
        if not mod_name or not attr:
            raise CacheError(f"--scorer '{spec}': expected MODULE:FUNCTION")
        try:
            spec = getattr(importlib.import_module(mod_name), attr)
        except (ImportError, AttributeError) as e:
            raise CacheError(f"--scorer '{spec}': cannot import ({e})") from None
        label = f"--scorer '{mod_name}:{attr}'"
    if isinstance(spec, (Scorer, FunctionScorer)):
        if spec.version is None and require_version:
            raise CacheError(f"{label}: the scorer has no version; pass scorer_version=")
        return spec
    if callable(spec):
        return _function_scorer(spec, label, require_version)
    raise CacheError(f"score function: expected None, 'module:function' or a callable, got {type(spec).__name__}")


def _with_optional(ms: Any, vals: Dict[str, np.ndarray], res: Any, n: int) -> Optional[np.ndarray]:
    """The set's score with its optional weighted metrics (v2's EC) where the result has them finite (NAVSIM's
    score includes EC when the scene has a previous frame): ``ms.score``; None when the result has none finite."""
    extra = {}
    for m in ms.optional:
        v = res.get(m) if isinstance(res, dict) else getattr(res, m, None)
        if v is not None:
            v = np.asarray(v, np.float64).reshape(-1)
            if v.shape == (n,) and np.any(np.isfinite(v)):
                extra[m] = np.where(np.isfinite(v), v, np.nan)
    if not extra:
        return None
    return ms.score({**vals, **extra})


def score_scene(metric: Any, poses: np.ndarray, interval_s: float, scorer: Any, metric_set: Any = None) -> bytes:
    """Score all anchors ``poses`` (N, T, 3) on one metric scene and return the packed ``3·N``-byte row.

    scorer: a scorer object (:func:`resolve_scorer`). metric_set: how to pack (``caches.packing``); None = the
    scorer's own ``metric_set``.
    Raises :class:`PackError` when the result cannot be packed or its ``score`` disagrees with the set's formula
    (v2: with or without EC, whichever the result's ``ec`` says; the row stores the one-stage sub-scores).
    """
    from .packing import packing_for

    packing = packing_for(metric_set if metric_set is not None else scorer.metric_set)
    ms = packing.metric_set
    n = int(poses.shape[0])
    res = scorer(metric, poses, interval_s)
    row = packing.pack(res, n)
    score = res["score"] if isinstance(res, dict) else getattr(res, "score", None)
    if score is not None:
        g = lambda k: np.asarray(res[k] if isinstance(res, dict) else getattr(res, k), np.float64)
        vals = {m: g(m) for m in ms.names}
        derived = ms.score(vals)
        with_optional = _with_optional(ms, vals, res, n)
        s = np.asarray(score, np.float64).reshape(-1)
        if s.shape != (n,):
            raise PackError(f"score has shape {np.shape(score)}, expected ({n},)")
        err = np.abs(s - (derived if with_optional is None else with_optional))
        if not np.all(err <= SCORE_CONSISTENCY_TOL):
            i = int(np.nanargmax(np.where(np.isfinite(err), err, np.inf)))
            label = ms.formula_label
            raise PackError(f"scorer's score {s[i]!r} at anchor {i} disagrees with {label} = {derived[i]!r}")
        q = packing.unpack(*packing.split(np.frombuffer(row, np.uint8), n))[SCORE_KEY]
        if np.max(np.abs(q - derived), initial=0.0) > PDMS_MAX_ERROR:  # cannot happen: bound is 5.5e-6
            raise PackError("EP quantisation changed the score by more than 1e-3")
    return row


# ================================================================================================ sources
class SceneSource:
    """Where scenes come from. ``tasks``: token -> picklable locator; ``spec``: picklable, rebuilds a loader."""

    kind = "abstract"

    def __init__(self, tasks: Dict[str, Any], spec: Tuple):
        self.tasks = tasks
        self.spec = spec
        self._hashes: Dict[str, str] = {}

    def hashes(self, tokens: Optional[Sequence[str]] = None) -> Dict[str, str]:
        """token -> sha256 of the scene file (``scenes`` sources: what the cache records per scored scene, so a
        scene changed under the same token is rescored); empty for sources without files of their own."""
        if self.kind != "scenes":
            return {}
        for t in self.tasks if tokens is None else tokens:
            if t not in self._hashes:
                self._hashes[t] = sha256_file(self.tasks[t])
        return {t: self._hashes[t] for t in (self.tasks if tokens is None else tokens)}


def scene_dir_source(scenes_dir: str) -> SceneSource:
    """Our ``*.scene.npz`` files under ``scenes_dir`` (recursively); the token is the file name stem."""
    from ..scenes.io import SCENE_SUFFIX, list_scene_files

    if not os.path.isdir(scenes_dir):
        raise CacheError(f"--scenes {scenes_dir}: not a directory")
    tasks: Dict[str, str] = {}
    dups: Dict[str, List[str]] = {}
    for p in list_scene_files(scenes_dir):
        tok = os.path.basename(p)[: -len(SCENE_SUFFIX)]
        if tok in tasks:
            dups.setdefault(tok, [tasks[tok]]).append(p)
        tasks[tok] = p
    if dups:
        t, ps = next(iter(dups.items()))
        raise CacheError(f"--scenes {scenes_dir}: {len(dups)} duplicate token(s), e.g. '{t}' in {ps}")
    if not tasks:
        raise CacheError(f"--scenes {scenes_dir}: no *{SCENE_SUFFIX} files found")
    src = SceneSource(tasks, ("scenes",))
    src.kind = "scenes"
    return src


def _import_navsim_adapter():
    try:
        return importlib.import_module("navsim_drivedpo.integrations.navsim_adapter")
    except ImportError as e:
        raise CacheError(
            f"--navsim-metric-cache needs NAVSIM v1.1 and nuPlan to be importable "
            f"(navsim_drivedpo.integrations.navsim_adapter could not be imported: {e})"
        ) from None


def _adapter_tokens(obj: Any) -> List[str]:
    if isinstance(obj, Mapping):
        return [str(t) for t in obj.keys()]
    if hasattr(obj, "tokens"):
        return [str(t) for t in obj.tokens]
    raise CacheError("open_metric_cache_dir returned neither a mapping token -> scene nor an object with .tokens/.load")


def _adapter_load(obj: Any, token: str) -> Any:
    if isinstance(obj, Mapping):
        v = obj[token]
        return v() if callable(v) else v
    return obj.load(token)


def navsim_metric_cache_source(cache_dir: str) -> SceneSource:
    """A NAVSIM v1.1 metric cache, through ``navsim_adapter.open_metric_cache_dir(cache_dir)``, which returns a
    mapping token -> MetricScene (or zero-argument callable giving one) or an object with ``tokens`` and
    ``load(token) -> MetricScene``. Workers call it again in their own process."""
    if not os.path.isdir(cache_dir):
        raise CacheError(f"--navsim-metric-cache {cache_dir}: not a directory")
    adapter = _import_navsim_adapter()
    try:
        opened = adapter.open_metric_cache_dir(cache_dir)
    except ImportError as e:
        raise CacheError(f"--navsim-metric-cache needs NAVSIM v1.1 and nuPlan to be importable ({e})") from None
    toks = _adapter_tokens(opened)
    if not toks:
        raise CacheError(f"--navsim-metric-cache {cache_dir}: the metric cache lists no tokens")
    src = SceneSource({t: t for t in toks}, ("navsim", os.path.abspath(cache_dir)))
    src.kind = "navsim-metric-cache"
    return src


class _Loader:
    """Per-process scene loader rebuilt from a source spec."""

    def __init__(self, spec: Tuple):
        self.spec = spec
        self._adapter_obj = None

    def __call__(self, token: str, locator: Any) -> Any:
        kind = self.spec[0]
        if kind == "scenes":
            from ..scenes.io import load_scene

            m = load_scene(locator, with_sensors=False).metric
            if m.token != token:
                raise CacheError(f"{locator}: file name says token '{token}' but the scene's token is '{m.token}'")
            return m
        if kind == "navsim":
            if self._adapter_obj is None:
                self._adapter_obj = _import_navsim_adapter().open_metric_cache_dir(self.spec[1])
            return _adapter_load(self._adapter_obj, locator)
        raise CacheError(f"unknown scene source kind {kind!r}")


class _Context:
    """Everything a worker needs to turn (token, locator) into a packed row."""

    def __init__(self, source_spec: Tuple, scorer_spec: Any, poses: np.ndarray, interval_s: float):
        self.load = _Loader(source_spec)
        self.scorer = resolve_scorer(scorer_spec, require_version=False)
        from ..scoring.allocator import keep_freed_memory

        keep_freed_memory()  # a scoring process of ours: freed chunk arrays stay mapped (opt-in, allocator.py)
        self.poses = poses
        self.interval_s = interval_s

    def run(self, token: str, locator: Any) -> SceneResult:
        try:
            metric = self.load(token, locator)
            return token, score_scene(metric, self.poses, self.interval_s, self.scorer), None
        except Exception as e:  # a failing scene is recorded, never fatal
            msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
            return token, None, f"{type(e).__name__}: {msg}" if msg else type(e).__name__


_WORKER_CTX: Optional[_Context] = None


def _worker_init(source_spec, scorer_spec, poses, interval_s, owner_pid=None) -> None:
    global _WORKER_CTX
    from ..common.processes import die_with_parent

    die_with_parent(owner_pid)  # a killed build (kill -9 of the building process alone) leaves no workers behind
    _WORKER_CTX = _Context(source_spec, scorer_spec, poses, interval_s)


def _worker_task(token: str, locator: Any) -> Tuple[SceneResult, Tuple[int, float]]:
    """The scene's result and (this worker's pid, its CPU seconds so far, start-up included)."""
    assert _WORKER_CTX is not None
    return _WORKER_CTX.run(token, locator), (os.getpid(), time.process_time())


_RAY_CTX: Dict[Any, _Context] = {}


def _ray_task(source_spec, scorer_spec, poses, interval_s, token, locator) -> SceneResult:
    key = (
        source_spec,
        scorer_spec
        if scorer_spec is None or isinstance(scorer_spec, str)
        else f"{getattr(scorer_spec, '__module__', '')}.{getattr(scorer_spec, '__qualname__', id(scorer_spec))}",
        poses.shape,
        float(interval_s),
    )
    ctx = _RAY_CTX.get(key)
    if ctx is None:
        ctx = _RAY_CTX[key] = _Context(source_spec, scorer_spec, np.asarray(poses), interval_s)
    return ctx.run(token, locator)


# ================================================================================================ writer
class CacheWriter:
    """Owns a cache directory during a build/import: creates or resumes it, commits shards atomically."""

    def __init__(
        self, out_dir: str, header: Dict[str, Any], plan: List[List[str]], scene_hashes: Optional[Dict[str, str]] = None
    ):
        self.dir = out_dir
        self.header = header
        self.plan = plan
        #: token -> sha256 of the scene file now (``scenes`` sources): recorded with each shard, and a recorded
        #: shard whose scenes changed since (or that records no hashes: an earlier version's) is not done
        self.scene_hashes = scene_hashes or None
        self.header_path = os.path.join(out_dir, HEADER_NAME)
        self.index_path = os.path.join(out_dir, INDEX_NAME)
        self.row_bytes = 3 * int(header["num_anchors"])
        self.resumed = False
        self._lock_fh = None
        self._intact_cache: Dict[int, bool] = {}
        if os.path.exists(out_dir) and not os.path.isdir(out_dir):
            raise CacheError(f"{out_dir}: exists and is not a directory; choose another --out")
        if (
            not os.path.exists(self.header_path)
            and os.path.isdir(out_dir)
            and any(not n.startswith(TMP_PREFIX) and n != LOCK_NAME for n in os.listdir(out_dir))
        ):
            raise CacheError(
                f"{out_dir}: exists, is not empty and has no {HEADER_NAME}: not a PDMS cache; choose another --out"
            )
        os.makedirs(out_dir, exist_ok=True)
        self._lock()
        try:
            self._open_or_create(header)
        except BaseException:
            self.close()
            raise

    def _open_or_create(self, header: Dict[str, Any]) -> None:
        out_dir, plan = self.dir, self.plan
        if os.path.exists(self.header_path):
            existing = read_json(self.header_path, "cache header")
            check_header(existing, self.header_path)
            problems = header_mismatches(existing, header)
            if problems:
                raise CacheError(
                    f"{out_dir}: refusing to write into an existing cache built differently: "
                    + "; ".join(problems)
                    + f". Build into a new --out directory (or delete {out_dir})."
                )
            self.resumed = True
        else:
            atomic_write_bytes(self.header_path, dumps_json(header))
        os.makedirs(os.path.join(out_dir, SHARD_DIR), exist_ok=True)
        self._clean_tmp()
        if os.path.exists(self.index_path):
            index = read_json(self.index_path, "cache index")
            check_index(index, self.index_path)
        else:
            index = empty_index(header)
        self.recorded: Dict[int, Dict[str, Any]] = {int(s["id"]): s for s in index["shards"]}
        for sid, e in self.recorded.items():
            if sid >= len(plan) or sorted(list(e["tokens"]) + list(e["failed"])) != plan[sid]:
                raise CacheError(f"{self.index_path}: shard {sid} does not match the plan (index from another build?)")
        self._write_index()

    def _lock(self) -> None:
        """Hold an exclusive advisory lock on DIR/.lock for the writer's lifetime (released by the OS on any exit,
        kill -9 included), so that two builds never write the same cache at once."""
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX
            return
        fh = open(os.path.join(self.dir, LOCK_NAME), "a")
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise CacheError(
                f"{self.dir}: another build or import is writing this cache right now (lock {LOCK_NAME} is held)"
            ) from None
        self._lock_fh = fh

    def close(self) -> None:
        """Release the directory lock."""
        if self._lock_fh is not None:
            self._lock_fh.close()
            self._lock_fh = None

    def __enter__(self) -> "CacheWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _clean_tmp(self) -> None:
        from ..common.atomic import remove_temp_files

        for d in (self.dir, os.path.join(self.dir, SHARD_DIR)):
            remove_temp_files(d)

    def is_done(self, sid: int) -> bool:
        """Recorded, without failed scenes, its file has the recorded size, and (``scenes`` sources) it was scored
        on the scene files as they are now."""
        e = self.recorded.get(sid)
        if e is None or e["failed"]:
            return False
        if self.scene_hashes is not None and e.get(SCENE_HASHES) != self._planned_hashes(sid):
            return False
        return self._intact(sid)

    def _intact(self, sid: int) -> bool:
        """The recorded shard's file is there with the recorded size and sha256 (what the loader checks): a resume
        reuses only what a reader would accept (hashed once per writer)."""
        if sid not in self._intact_cache:
            e = self.recorded[sid]
            p = os.path.join(self.dir, e["file"])
            self._intact_cache[sid] = (
                os.path.isfile(p)
                and os.path.getsize(p) == e["bytes"] == len(e["tokens"]) * self.row_bytes
                and sha256_file(p) == e["sha256"]
            )
        return self._intact_cache[sid]

    def damaged(self) -> List[int]:
        """Recorded shards (without failures, scored on the scenes as they are) whose file is missing, of another
        size or fails its sha256: rebuilt by this build (``cache build`` says so)."""
        return [
            s
            for s, e in sorted(self.recorded.items())
            if not e["failed"]
            and (self.scene_hashes is None or e.get(SCENE_HASHES) == self._planned_hashes(s))
            and not self._intact(s)
        ]

    def _planned_hashes(self, sid: int) -> Optional[Dict[str, str]]:
        if self.scene_hashes is None:
            return None
        return {t: self.scene_hashes[t] for t in self.plan[sid]}

    def stale(self) -> List[int]:
        """Recorded shards (without failures) that are not done only because their scenes changed or they
        record no scene hashes: rescored by this build."""
        if self.scene_hashes is None:
            return []
        return [
            s
            for s, e in sorted(self.recorded.items())
            if not e["failed"] and e.get(SCENE_HASHES) != self._planned_hashes(s)
        ]

    def pending(self) -> List[int]:
        return [sid for sid in range(len(self.plan)) if not self.is_done(sid)]

    def commit(self, sid: int, results: Dict[str, Tuple[Optional[bytes], Optional[str]]]) -> Dict[str, Any]:
        """Write shard ``sid`` from per-token results (all plan tokens of the shard), then record it."""
        toks, rows, failed = [], [], {}
        for t in self.plan[sid]:
            row, reason = results[t]
            if row is None:
                failed[t] = reason or "unknown failure"
            else:
                if len(row) != self.row_bytes:
                    raise CacheError(f"internal: row of {t} has {len(row)} bytes, expected {self.row_bytes}")
                toks.append(t)
                rows.append(row)
        data = b"".join(rows)
        rel = shard_file(sid)
        atomic_write_bytes(os.path.join(self.dir, rel), data)  # 1) the shard, complete on disk
        entry = {
            "id": sid,
            "file": rel,
            "tokens": toks,
            "bytes": len(data),
            "sha256": sha256_bytes(data),
            "failed": failed,
        }
        if self.scene_hashes is not None:
            entry[SCENE_HASHES] = self._planned_hashes(sid)
        self.recorded[sid] = entry
        self._intact_cache.pop(sid, None)
        self._write_index()  # 2) only then the index says it exists
        return entry

    def _write_index(self) -> None:
        index = empty_index(self.header)
        index["shards"] = [self.recorded[s] for s in sorted(self.recorded)]
        index["complete"] = len(self.recorded) == len(self.plan)
        atomic_write_bytes(self.index_path, dumps_json(index))

    def failed(self) -> Dict[str, str]:
        out: Dict[str, str] = {}
        for s in sorted(self.recorded):
            out.update(self.recorded[s]["failed"])
        return dict(sorted(out.items()))


def header_mismatches(existing: Dict[str, Any], wanted: Dict[str, Any]) -> List[str]:
    """Human-readable differences that forbid resuming ``existing`` as ``wanted``."""
    p: List[str] = []
    ea, wa = existing["anchors"], wanted["anchors"]
    if ea.get("sha256") != wa.get("sha256") or ea.get("shape") != wa.get("shape"):
        p.append(
            f"anchor vocabulary differs (cache: shape {ea.get('shape')} sha256 {str(ea.get('sha256'))[:16]}…; "
            f"given: shape {wa.get('shape')} sha256 {str(wa.get('sha256'))[:16]}…)"
        )
    if existing.get("scorer_version") != wanted.get("scorer_version"):
        p.append(
            f"scorer version differs (cache: '{existing.get('scorer_version')}'; this scorer: "
            f"'{wanted.get('scorer_version')}')"
        )
    ep, wp = existing["plan"], wanted["plan"]
    if ep.get("tokens_sha256") != wp.get("tokens_sha256") or ep.get("num_scenes") != wp.get("num_scenes"):
        p.append(
            f"scene set differs (cache planned for {ep.get('num_scenes')} scenes, the source has {wp.get('num_scenes')}"
            + ("" if ep.get("num_scenes") != wp.get("num_scenes") else ", different tokens")
            + ")"
        )
    if ep.get("shard_size") != wp.get("shard_size"):
        p.append(f"shard size differs (cache: {ep.get('shard_size')}; given: {wp.get('shard_size')})")
    if existing.get("source", {}).get("kind") != wanted.get("source", {}).get("kind"):
        p.append(
            f"source kind differs (cache: {existing.get('source', {}).get('kind')}; given: "
            f"{wanted.get('source', {}).get('kind')})"
        )
    return p


# ================================================================================================ runners
def _run_serial(ctx: _Context, tasks: Sequence[Tuple[str, Any]]) -> Iterator[SceneResult]:
    for token, loc in tasks:
        yield ctx.run(token, loc)


def _default_start_method() -> str:
    import multiprocessing as mp

    return "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


#: thread-count variables of the BLAS / OpenMP runtimes, set to 1 for the pool's workers (unless already set)
WORKER_BLAS_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")
#: forkserver preload for our scorer: the server imports it once (scorer, numba kernels loaded by a warm-up)
#: and every worker is forked with them in memory (see :mod:`.preload`)
SCORER_PRELOAD = "navsim_drivedpo.caches.preload"


def _preloads_scorer(scorer_spec: Any) -> bool:
    return scorer_spec is None or (isinstance(scorer_spec, str) and scorer_spec.startswith("navsim_drivedpo.scoring"))


def _run_pool(
    workers: int,
    start_method: Optional[str],
    init_args: Tuple,
    tasks: Sequence[Tuple[str, Any]],
    cpu: Optional[Dict[int, float]] = None,
) -> Iterator[SceneResult]:
    """Results of ``tasks`` from ``workers`` processes (at most 4 tasks in flight per worker: each task is a
    (token, locator) pair, the anchors travel once per worker in the initializer). ``cpu``: filled with each
    worker's CPU seconds (pid -> seconds, start-up included). With the forkserver start method and our
    scorer, the server preloads :data:`SCORER_PRELOAD` so that no worker pays the imports and the kernel
    loading itself."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    method = start_method or _default_start_method()
    ctx = mp.get_context(method)
    if method == "forkserver" and _preloads_scorer(init_args[1]):
        # takes effect when this process starts its forkserver (the first pool); '__main__' is the default
        ctx.set_forkserver_preload(["__main__", SCORER_PRELOAD])
    cpu = {} if cpu is None else cpu
    # the workers parallelise over scenes: each runs BLAS on one thread (N workers x all-core BLAS thread pools
    # oversubscribe the cores), unless the caller set the variables; the environment is the workers' (and the
    # forkserver's) at their start, and this process's own BLAS is loaded already
    saved = {v: os.environ.get(v) for v in WORKER_BLAS_VARS}
    for v in WORKER_BLAS_VARS:
        os.environ.setdefault(v, "1")
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=init_args)
    window = 4 * workers
    it = iter(tasks)
    inflight = set()
    try:
        for token, loc in it:
            inflight.add(ex.submit(_worker_task, token, loc))
            if len(inflight) >= window:
                break
        while inflight:
            done, inflight = wait(inflight, return_when=FIRST_COMPLETED)
            for f in done:
                res, (pid, seconds) = f.result()
                cpu[pid] = max(cpu.get(pid, 0.0), seconds)
                nxt = next(it, None)
                if nxt is not None:
                    inflight.add(ex.submit(_worker_task, *nxt))
                yield res
    except (BrokenProcessPool, BrokenPipeError, EOFError) as e:
        raise CacheError(
            f"a worker process died or could not start ({type(e).__name__}: {e}); the shards committed so far "
            f"are kept: rerun the same command to resume"
        ) from None
    finally:
        ex.shutdown(wait=True, cancel_futures=True)
        for v, val in saved.items():
            if val is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = val


def _run_ray(
    address: Optional[str], workers: int, source_spec, scorer_spec, poses, interval_s, tasks: Sequence[Tuple[str, Any]]
) -> Iterator[SceneResult]:
    try:
        import ray
    except ImportError:
        raise CacheError("--ray needs the optional extra 'ray' (pip install 'navsim-drivedpo[ray]')") from None
    started = False
    if not ray.is_initialized():
        kw: Dict[str, Any] = {"logging_level": "WARNING", "log_to_driver": False}
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(include_dashboard=False, **kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(_ray_task)
        poses_ref = ray.put(poses)
        window = max(4, 2 * int(ray.cluster_resources().get("CPU", workers or 1)))
        it = iter(tasks)
        refs: List[Any] = []
        for token, loc in it:
            refs.append(remote.remote(source_spec, scorer_spec, poses_ref, interval_s, token, loc))
            if len(refs) >= window:
                break
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            for r in done:
                try:
                    yield ray.get(r)
                except ray.exceptions.RayError as e:
                    raise CacheError(
                        f"a Ray task failed outside the scorer ({type(e).__name__}); the shards committed so far "
                        f"are kept: rerun to resume"
                    ) from None
                nxt = next(it, None)
                if nxt is not None:
                    refs.append(remote.remote(source_spec, scorer_spec, poses_ref, interval_s, *nxt))
    finally:
        if started:
            ray.shutdown()


# ================================================================================================ build
@dataclass
class BuildReport:
    """What a build run did. ``failed``: token -> reason for every failed scene in the cache after this run."""

    out_dir: str
    num_scenes: int
    num_anchors: int
    num_shards: int
    scorer_version: str
    resumed: bool = False
    shards_skipped: int = 0
    shards_built: int = 0
    #: recorded shards rescored because a scene file changed since (or they record no scene hashes)
    shards_stale: int = 0
    #: recorded shards rebuilt because their file was missing, truncated or failed its sha256
    shards_damaged: int = 0
    scenes_scored: int = 0
    seconds: float = 0.0
    failed: Dict[str, str] = field(default_factory=dict)
    #: CPU seconds of the scoring processes: this process with one worker, the sum over the workers (start-up
    #: included) with ``workers`` > 1; None on Ray (not measured)
    cpu_seconds: Optional[float] = None
    #: seconds from the start of the run to its first scene result (worker start-up plus one scene)
    first_result_s: Optional[float] = None
    #: seconds from the first scene result to the last (the steady state, without start-up)
    steady_seconds: Optional[float] = None

    @property
    def steady_scenes_per_s(self) -> float:
        """Scenes per second after the first result: (scored - 1) / steady_seconds (start-up excluded)."""
        if not self.steady_seconds or self.scenes_scored < 2:
            return float("nan")
        return (self.scenes_scored - 1) / self.steady_seconds

    @property
    def anchor_scenes_per_s(self) -> float:
        """Scored (anchor, scene) pairs per second in this run."""
        return self.scenes_scored * self.num_anchors / self.seconds if self.seconds > 0 else float("nan")

    @property
    def ok(self) -> bool:
        return not self.failed


def build_cache(
    out_dir: str,
    anchors: Any,
    *,
    scenes_dir: Optional[str] = None,
    navsim_metric_cache: Optional[str] = None,
    source: Optional[SceneSource] = None,
    workers: int = 1,
    ray: bool = False,
    ray_address: Optional[str] = None,
    shard_size: int = DEFAULT_SHARD_SIZE,
    score_fn: Any = None,
    scorer_version: Optional[str] = None,
    start_method: Optional[str] = None,
    progress: bool = True,
    metric_set: Any = None,
) -> BuildReport:
    """Build (or resume) the per-anchor PDMS cache of ``anchors`` over a scene set into ``out_dir``.

    anchors: path of an (N, 40|8, 3) ``.npy``, an array or :class:`Anchors`; interval 0.1 s (40 poses) or 0.5 s (8).
    Exactly one of scenes_dir (our ``*.scene.npz``), navsim_metric_cache (NAVSIM v1.1 metric cache via the adapter)
    or source. workers: local processes (1 = in this process); ray: run on Ray (``ray_address`` or
    ``ray.init()`` defaults; an already initialised Ray is used as is). score_fn: see :func:`resolve_scorer`
    (default: our PDM scorer, imported lazily). Returns a :class:`BuildReport`; failed scenes are in
    ``report.failed`` (and in ``index.json``), never raised. Raises :class:`CacheError` for unusable inputs or a
    cache built with another vocabulary / scorer / scene set. metric_set: ``v1.1`` (default) or ``v2`` (NAVSIM v2
    one-stage sub-scores; default scorer :data:`V2_SCORER`); the scorer must produce that set.
    """
    t0 = time.perf_counter()
    a: Anchors = as_anchors(anchors)
    n_src = sum(x is not None for x in (scenes_dir, navsim_metric_cache, source))
    if n_src != 1:
        raise CacheError("give exactly one scene source: --scenes DIR or --navsim-metric-cache DIR")
    if workers < 1:
        raise CacheError(f"--workers must be >= 1, got {workers}")
    if source is None:
        source = (
            scene_dir_source(scenes_dir) if scenes_dir is not None else navsim_metric_cache_source(navsim_metric_cache)
        )
    scorer = resolve_scorer(score_fn, require_version=scorer_version is None, metric_set=metric_set)
    version = str(scorer_version) if scorer_version is not None else scorer.version
    from ..scoring.metric_sets import get_metric_set

    try:
        wanted = get_metric_set(metric_set).name
    except ValueError as e:
        raise CacheError(f"--metric-set: {e}") from None
    if scorer.metric_set != wanted:
        raise CacheError(f"--metric-set {wanted}: the scorer {scorer!r} produces the {scorer.metric_set} metric set")
    if score_fn is None and wanted != "v1.1":
        score_fn = V2_SCORER
    if callable(score_fn) and workers > 1 and not ray:
        import pickle

        try:
            pickle.dumps(score_fn)
        except Exception:
            raise CacheError(
                f"score function {score_fn!r} cannot be sent to worker processes (not importable by name); "
                f"define it at module level and pass it, or pass 'module:function'"
            ) from None
    plan = plan_shards(source.tasks.keys(), shard_size)
    tokens = [t for chunk in plan for t in chunk]
    header = make_header(a, version, tokens, shard_size, source.kind, metric_set=wanted)
    with CacheWriter(out_dir, header, plan, source.hashes(tokens)) as writer:
        return _build_into(
            writer, a, source, plan, tokens, version, score_fn, workers, ray, ray_address, start_method, progress, t0
        )


def _build_into(
    writer: CacheWriter,
    a: Anchors,
    source: SceneSource,
    plan: List[List[str]],
    tokens: List[str],
    version: str,
    scorer_spec: Any,
    workers: int,
    ray: bool,
    ray_address: Optional[str],
    start_method: Optional[str],
    progress: bool,
    t0: float,
) -> BuildReport:
    out_dir = writer.dir
    pending = writer.pending()
    report = BuildReport(
        out_dir,
        len(tokens),
        a.num,
        len(plan),
        version,
        resumed=writer.resumed,
        shards_skipped=len(plan) - len(pending),
        shards_stale=len(writer.stale()),
        shards_damaged=len(writer.damaged()),
    )
    tasks = [(t, source.tasks[t]) for sid in pending for t in plan[sid]]
    shard_of = {t: sid for sid in pending for t in plan[sid]}
    buffers: Dict[int, Dict[str, Tuple[Optional[bytes], Optional[str]]]] = {sid: {} for sid in pending}
    cpu0 = time.process_time()
    worker_cpu: Dict[int, float] = {}
    t_first = t_last = None
    if tasks:
        if ray:
            results = _run_ray(ray_address, workers, source.spec, scorer_spec, a.poses, a.interval_s, tasks)
        elif workers == 1:
            ctx = _Context(source.spec, scorer_spec, a.poses, a.interval_s)
            results = _run_serial(ctx, tasks)
        else:
            init = (source.spec, scorer_spec, a.poses, a.interval_s, os.getpid())
            results = _run_pool(workers, start_method, init, tasks, worker_cpu)
        from tqdm import tqdm

        done_before = len(tokens) - len(tasks)
        bar = tqdm(
            total=len(tokens),
            initial=done_before,
            unit="scene",
            desc="cache build",
            disable=not progress,
            dynamic_ncols=True,
            smoothing=0.05,
            file=sys.stderr,
        )
        n_failed = 0
        try:
            for token, row, reason in results:
                t_last = time.perf_counter()
                t_first = t_last if t_first is None else t_first
                sid = shard_of[token]
                buffers[sid][token] = (row, reason)
                report.scenes_scored += 1
                n_failed += row is None
                bar.update(1)
                if n_failed:
                    bar.set_postfix(failed=n_failed, refresh=False)
                if len(buffers[sid]) == len(plan[sid]):
                    writer.commit(sid, buffers.pop(sid))
                    report.shards_built += 1
        finally:
            bar.close()
            close = getattr(results, "close", None)
            if close:
                close()
    report.failed = writer.failed()
    report.seconds = time.perf_counter() - t0
    if tasks and t_first is not None:
        report.first_result_s = t_first - t0
        report.steady_seconds = t_last - t_first
    if not ray:
        report.cpu_seconds = sum(worker_cpu.values()) if workers > 1 else time.process_time() - cpu0
    return report
