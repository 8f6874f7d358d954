"""``cache verify`` (integrity and completeness) and ``cache stats`` (distributions, size) for a PDMS cache."""

from __future__ import annotations

import os
from typing import Any, Dict, List, Optional, Set

import numpy as np

from ..scoring.metric_sets import SCORE_KEY
from .format import (
    BYTES_PER_ANCHOR,
    HEADER_NAME,
    INDEX_NAME,
    PDMS_TAU,
    SHARD_DIR,
    TMP_PREFIX,
    CacheError,
    as_anchors,
    check_header,
    check_index,
    index_problems,
    invalid_flags,
    read_json,
    scene_hash_problems,
    sha256_file,
    shard_file,
)


def verify_cache(
    cache_dir: str, scenes_dir: Optional[str] = None, anchors: Any = None, checksums: bool = True
) -> List[str]:
    """Check a cache directory; return the list of problems (empty = healthy).

    Checks: header format/version/layout; index format, shard ids, plan conformity (sorted tokens in fixed
    chunks), duplicate tokens; every shard file present with size = rows·3·N, its sha256 (``checksums``) and
    its packed flags valid; completeness (every planned shard recorded, scored + failed = planned scenes,
    token-set hash); failed scenes; stray temporary files and unrecorded shard files; against ``scenes_dir``
    (the scene tokens present in the cache and vice versa) and ``anchors`` (vocabulary hash) when given.
    """
    hp, ip = os.path.join(cache_dir, HEADER_NAME), os.path.join(cache_dir, INDEX_NAME)
    if not os.path.isdir(cache_dir):
        return [f"{cache_dir}: not a directory"]
    try:
        header = read_json(hp, "cache header")
        check_header(header, hp)
    except CacheError as e:
        return [str(e)]
    try:
        index = read_json(ip, "cache index")
        check_index(index, ip)
    except CacheError as e:
        return [str(e)]
    problems: List[str] = list(index_problems(header, index, ip))
    seen: Dict[str, int] = {}
    failed: Dict[str, str] = {}
    recorded = set()
    for e in index["shards"]:
        sid = e["id"]
        if isinstance(sid, bool) or not isinstance(sid, int) or not 0 <= sid < header["plan"]["num_shards"]:
            continue  # reported by index_problems
        recorded.add(sid)
        for t in list(e["tokens"]) + list(e["failed"]):
            seen[t] = sid
        failed.update(e["failed"])
        problems.extend(_shard_problems(cache_dir, header, e, checksums))
    for t, why in sorted(failed.items()):
        problems.append(f"scene '{t}' failed: {why}")
    problems.extend(_stray_files(cache_dir, recorded))
    if scenes_dir is not None:
        problems.extend(_scene_dir_problems(cache_dir, header, index, scenes_dir, set(seen), set(failed)))
    if anchors is not None:
        a = as_anchors(anchors)
        if a.sha256 != header["anchors"]["sha256"]:
            problems.append(
                f"anchor vocabulary differs from the cache's (given sha256 {a.sha256[:16]}…, "
                f"cache {header['anchors']['sha256'][:16]}…)"
            )
    return problems


def _shard_problems(cache_dir: str, header: Dict[str, Any], e: Dict[str, Any], checksums: bool) -> List[str]:
    """One recorded shard's file: present, of the recorded size, its sha256 (``checksums``), its packed flags."""
    n = int(header["num_anchors"])
    row_bytes = BYTES_PER_ANCHOR * n
    path = os.path.join(cache_dir, e["file"])
    want = len(e["tokens"]) * row_bytes
    if not os.path.isfile(path):
        return [f"{path}: shard file missing"]
    size = os.path.getsize(path)
    if size != want or e["bytes"] != want:
        return [
            f"{path}: size {size} bytes, expected {want} ({len(e['tokens'])} scenes x {row_bytes} bytes; index "
            f"says {e['bytes']}): truncated or corrupt"
        ]
    problems = []
    if checksums and sha256_file(path) != e["sha256"]:
        problems.append(f"{path}: sha256 mismatch with index.json (corrupt shard)")
    if want:
        m = np.memmap(path, dtype=np.uint8, mode="r", shape=(len(e["tokens"]), row_bytes))
        bad = invalid_flags(m[:, :n], header.get("metric_set"))
        if bad.any():
            r, a = (int(x) for x in np.argwhere(bad)[0])
            problems.append(
                f"{path}: {int(bad.sum())} invalid packed flag byte(s), first for token '{e['tokens'][r]}' anchor {a}"
            )
        del m
    return problems


def _stray_files(cache_dir: str, recorded: Set[int]) -> List[str]:
    """Leftover temporary files (in the directory and its shard folder) and shard files the index does not record."""
    problems = []
    for d in (cache_dir, os.path.join(cache_dir, SHARD_DIR)):
        if os.path.isdir(d):
            for name in sorted(os.listdir(d)):
                if name.startswith(TMP_PREFIX):
                    problems.append(
                        f"{os.path.join(d, name)}: leftover temporary file (interrupted build; a resume removes it)"
                    )
    sd = os.path.join(cache_dir, SHARD_DIR)
    if os.path.isdir(sd):
        known = {os.path.basename(shard_file(s)) for s in recorded}
        for name in sorted(os.listdir(sd)):
            if not name.startswith(TMP_PREFIX) and name not in known:
                problems.append(f"{os.path.join(sd, name)}: shard file not recorded in index.json (interrupted build)")
    return problems


def _scene_dir_problems(
    cache_dir: str, header: Dict[str, Any], index: Dict[str, Any], scenes_dir: str, have: Set[str], failed: Set[str]
) -> List[str]:
    """The cache against a scene directory: scenes without scores, cached tokens not there, changed scene files.
    ``have``: the tokens the index records (scored or failed); ``failed``: the failed ones."""
    from .sources import scene_dir_source

    try:
        source = scene_dir_source(scenes_dir)
    except CacheError as e:
        return [str(e)]
    problems = []
    want = set(source.tasks)
    scored = have - failed
    miss = sorted(want - scored)
    extra = sorted(have - want)
    if miss:
        problems.append(f"{len(miss)} scene(s) of {scenes_dir} have no scores in the cache (e.g. {miss[:5]})")
    if extra:
        problems.append(f"{len(extra)} cached token(s) are not in {scenes_dir} (e.g. {extra[:5]})")
    problems.extend(scene_hash_problems(cache_dir, header, index, source.hashes(sorted(want & scored))))
    return problems


def _dir_bytes(d: str) -> int:
    total = 0
    for root, _, files in os.walk(d):
        for f in files:
            try:
                total += os.path.getsize(os.path.join(root, f))
            except OSError:
                pass
    return total


#: quantiles reported by :func:`cache_stats` (EP and PDMS)
_QUANTILES = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)
#: PDMS histogram resolution of :func:`cache_stats` (bins of 1e-4)
_PDMS_BINS = 10000


def cache_stats(cache_dir: str, tau: float = PDMS_TAU) -> Dict[str, Any]:
    """Distributions and size of a cache (streamed shard by shard).

    Returns a JSON-able dict: scenes, anchors, failed, per discrete metric the share of each value, EP and PDMS
    mean / quantiles, ``pdms_below_tau`` (share of (scene, anchor) pairs with PDMS < tau), the mean over scenes
    of the best anchor's PDMS and the share of scenes with no anchor >= tau, bytes on disk and bytes per anchor
    per scene (shard data only, and everything in the directory).
    """
    from .loader import PDMSCache

    c = PDMSCache(cache_dir, allow_incomplete=True)
    n = c.num_anchors
    pk = c.packing
    t = _tally(c, tau)
    scenes = t["scenes"]
    pairs = scenes * n
    disk = _dir_bytes(c.dir)
    return {
        "cache_dir": c.dir,
        "scenes": scenes,
        "anchors": n,
        "failed": len(c.failed),
        "scorer_version": c.scorer_version,
        "vocab_sha256": c.vocab_hash,
        "interval_s": c.interval_s,
        "metric_set": c.metric_set,
        "score_name": pk.metric_set.score_name,
        "metrics": _metric_shares(pk, t["counts"], t["ep_hist"], pairs),
        "pdms": {"mean": t["pdms_sum"] / pairs if pairs else None, **_quantiles(t["pdms_hist"], _PDMS_BINS)},
        "tau": tau,
        "pdms_below_tau": t["below"] / pairs if pairs else None,
        "best_anchor_pdms_mean": t["best_sum"] / scenes if scenes else None,
        "scenes_without_anchor_above_tau": t["no_good"] / scenes if scenes else None,
        "bytes_on_disk": disk,
        "shard_bytes": t["shard_bytes"],
        "bytes_per_anchor_per_scene": t["shard_bytes"] / pairs if pairs else None,
        "bytes_per_anchor_per_scene_on_disk": disk / pairs if pairs else None,
    }


def _tally(c: Any, tau: float) -> Dict[str, Any]:
    """One pass over the shards of the cache ``c``: value counts per discrete metric, EP and PDMS histograms,
    PDMS sums and counts against ``tau``, scenes and shard bytes."""
    pk = c.packing
    ep_scale = pk.ep_scale
    t: Dict[str, Any] = {
        "counts": {m: np.zeros(len(v), np.int64) for m, v in pk.discrete_values.items()},
        "ep_hist": np.zeros(ep_scale + 1, np.int64),
        "pdms_hist": np.zeros(_PDMS_BINS + 1, np.int64),
        "below": 0,
        "pdms_sum": 0.0,
        "best_sum": 0.0,
        "no_good": 0,
        "scenes": 0,
        "shard_bytes": 0,
    }
    counts = t["counts"]
    for toks, flags, ep in c.iter_shards():
        if not toks:
            continue
        t["scenes"] += len(toks)
        t["shard_bytes"] += flags.size + 2 * ep.size
        for m, (bit, width) in pk.flag_bits.items():
            code = (flags >> bit) & ((1 << width) - 1)
            counts[m] += np.bincount(code.reshape(-1), minlength=len(counts[m]))[: len(counts[m])]
        for m, bit in pk.word_bits.items():
            counts[m] += np.bincount(((ep >> bit) & 1).reshape(-1), minlength=2)[:2]
        t["ep_hist"] += np.bincount((ep & ep_scale).reshape(-1), minlength=ep_scale + 1)
        p = pk.unpack(flags, ep)[SCORE_KEY]
        t["below"] += int((p < tau).sum())
        t["pdms_sum"] += float(p.sum())
        best = p.max(axis=1)
        t["best_sum"] += float(best.sum())
        t["no_good"] += int((best < tau).sum())
        t["pdms_hist"] += np.bincount(
            np.clip(np.rint(p * _PDMS_BINS), 0, _PDMS_BINS).astype(np.int64).reshape(-1), minlength=_PDMS_BINS + 1
        )
    return t


def _quantiles(hist: np.ndarray, scale: int) -> Dict[str, float]:
    """``q00`` .. ``q100`` of a histogram of values ``i / scale`` (empty without counts)."""
    if hist.sum() == 0:
        return {}
    cdf = np.cumsum(hist) / hist.sum()
    return {f"q{int(q * 100):02d}": float(np.searchsorted(cdf, q if q > 0 else 1e-12) / scale) for q in _QUANTILES}


def _metric_shares(pk: Any, counts: Dict[str, np.ndarray], ep_hist: np.ndarray, pairs: int) -> Dict[str, Any]:
    """Per metric of the packing: EP's mean, quantiles and shares of 0 and 1; the others' share of each value."""
    ep_scale = pk.ep_scale
    discrete = pk.discrete_values
    ep_vals = np.arange(ep_scale + 1) / ep_scale
    metrics: Dict[str, Any] = {}
    for m in pk.metrics:
        if m == "ep":
            metrics[m] = {
                "mean": float((ep_hist * ep_vals).sum() / pairs) if pairs else None,
                **_quantiles(ep_hist, ep_scale),
                "share_0": float(ep_hist[0] / pairs) if pairs else None,
                "share_1": float(ep_hist[-1] / pairs) if pairs else None,
            }
        else:
            metrics[m] = {str(v): (float(counts[m][i] / pairs) if pairs else None) for i, v in enumerate(discrete[m])}
    return metrics


def format_stats(s: Dict[str, Any]) -> str:
    """A human-readable table of :func:`cache_stats`."""

    def f(x, d=4):
        return "-" if x is None else f"{x:.{d}f}"

    lines = [
        f"PDMS cache {s['cache_dir']}",
        f"  scenes {s['scenes']} (failed {s['failed']}), anchors {s['anchors']} at {s['interval_s']} s, scorer "
        f"{s['scorer_version']}",
        f"  vocabulary sha256 {s['vocab_sha256']}",
        "",
        "  metric  distribution",
    ]
    for m, d in s["metrics"].items():
        if m == "ep":
            body = (
                f"mean {f(d.get('mean'))}  "
                + "  ".join(f"{k} {f(v)}" for k, v in d.items() if k.startswith("q"))
                + f"  =0 {f(d.get('share_0'))}  =1 {f(d.get('share_1'))}"
            )
        else:
            body = "  ".join(f"={k}: {f(v)}" for k, v in d.items())
        lines.append(f"  {m.upper():<6}  {body}")
    p = s["pdms"]
    lines.append(
        f"  {s.get('score_name', 'pdms').upper():<6}  mean {f(p.get('mean'))}  "
        + "  ".join(f"{k} {f(v)}" for k, v in p.items() if k.startswith("q"))
    )
    lines += [
        "",
        f"  share of anchors with PDMS < tau={s['tau']}: {f(s['pdms_below_tau'])}",
        f"  best-anchor PDMS, mean over scenes: {f(s['best_anchor_pdms_mean'])}; scenes with no anchor >= tau: "
        f"{f(s['scenes_without_anchor_above_tau'])}",
        f"  size on disk {s['bytes_on_disk']:,} bytes (shards {s['shard_bytes']:,})",
        f"  bytes per anchor per scene: {f(s['bytes_per_anchor_per_scene'], 3)} (shard data), "
        f"{f(s['bytes_per_anchor_per_scene_on_disk'], 3)} (all files)",
    ]
    return "\n".join(lines)
