"""Writing a cache directory: :class:`CacheWriter` creates or resumes one (the header, the lock, the index),
decides which planned shards are still to do (missing, failed, stale scenes, damaged files) and commits each shard
atomically (the shard file first, then the index that records it). Used by the builder and by ``import-gtrs``."""

from __future__ import annotations

import os
from typing import Any, Dict, List, Optional, Tuple

from .format import (
    HEADER_NAME,
    INDEX_NAME,
    LOCK_NAME,
    SCENE_HASHES,
    SHARD_DIR,
    TMP_PREFIX,
    CacheError,
    atomic_write_bytes,
    check_header,
    check_index,
    dumps_json,
    empty_index,
    read_json,
    sha256_bytes,
    sha256_file,
    shard_file,
)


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
