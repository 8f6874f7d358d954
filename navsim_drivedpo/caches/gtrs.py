"""Interop with the per-token score pickles of GTRS / Hydra-MDP: ``{token: {metric_name: np.ndarray (N,)}}``.

Metric names are NAVSIM's (``no_at_fault_collisions, drivable_area_compliance, driving_direction_compliance,
ego_progress, time_to_collision_within_bound, comfort``). Export writes such a pickle from a cache (the GTRS
format *is* a pickle; our own cache format never is). Import reads one through :class:`RestrictedUnpickler`,
which admits only numpy array / dtype / scalar reconstruction and plain builtin containers, and refuses any
other global (``os.system``, ``builtins.eval``, torch, …) before anything is executed.
"""

from __future__ import annotations

import io
import os
import pickle
from typing import Any, Dict

import numpy as np

from ..common.safe_pickle import NUMPY_GLOBALS, builtin_globals
from ..common.safe_pickle import RestrictedUnpickler as _Restricted
from ..common.safe_pickle import UnsafePickleError  # noqa: F401  (re-exported: the one class)
from .builder import BuildReport
from .writer import CacheWriter
from .format import DEFAULT_SHARD_SIZE, CacheError, PackError, as_anchors, atomic_write_bytes, make_header, plan_shards
from ..scoring.metric_sets import METRIC_SETS
from .packing import PACKING_V1_1, Packing, packing_for

#: the data builtins a score pickle may construct (also under Python 2's ``__builtin__`` name)
_DATA_BUILTINS = (
    "dict",
    "list",
    "tuple",
    "set",
    "frozenset",
    "str",
    "bytes",
    "bytearray",
    "int",
    "float",
    "complex",
    "bool",
)

#: (module, name) globals a score pickle may reference
ALLOWED_GLOBALS = (
    NUMPY_GLOBALS
    | frozenset(
        {
            ("numpy.core.numeric", "_frombuffer"),
            ("numpy._core.numeric", "_frombuffer"),
            ("_codecs", "encode"),  # protocol <= 2 stores bytes as _codecs.encode(str, 'latin1')
            ("collections", "OrderedDict"),
        }
    )
    | builtin_globals(_DATA_BUILTINS)
    | builtin_globals(_DATA_BUILTINS + ("unicode", "long"), "__builtin__")
)


def _refusal(path: str):
    return lambda module, name: (
        f"{path}: refusing to load pickle: forbidden global '{module}.{name}' "
        f"(a score pickle may only contain dicts, lists, strings, numbers and numpy arrays)"
    )


class RestrictedUnpickler(_Restricted):
    """The common restricted unpickler (:mod:`navsim_drivedpo.common.safe_pickle`) with :data:`ALLOWED_GLOBALS`."""

    def __init__(self, fh, path: str = "<pickle>"):
        super().__init__(fh, ALLOWED_GLOBALS, message=_refusal(path), fix_imports=False)
        self.path = path


def restricted_load(path: str) -> Any:
    """Load a pickle file through :class:`RestrictedUnpickler`.

    Raises :class:`UnsafePickleError` (a global outside the allow-list) or :class:`CacheError` (missing or unreadable
    file)."""
    from ..common.bounded_io import read_regular_file
    from ..common.safe_pickle import MAX_PICKLE_BYTES

    if not os.path.lexists(path):
        raise CacheError(f"{path}: score pickle not found")
    # a regular file of bounded size only: a FIFO never hangs, /dev/zero is never read
    raw = read_regular_file(path, MAX_PICKLE_BYTES, lambda reason: UnsafePickleError(f"{path}: {reason}"))
    try:
        return RestrictedUnpickler(io.BytesIO(raw), path).load()
    except UnsafePickleError as e:  # (the memory-bomb refusals of the opcode scan name no file: name it here)
        if str(e).startswith(f"{path}: "):
            raise
        raise UnsafePickleError(f"{path}: {e}") from None
    except Exception as e:  # truncated / not a pickle
        raise CacheError(f"{path}: not a readable score pickle ({type(e).__name__}: {e})") from None


def export_gtrs(cache_dir: str, out_path: str, dtype: str = "float32") -> int:
    """Write ``{token: {navsim_metric_name: array (N,) dtype}}`` for every scored token; returns the token count.

    The whole dict is built in memory (≈ 6·N·itemsize bytes per scene) before the atomic write."""
    from .loader import PDMSCache

    if dtype not in ("float32", "float64"):
        raise CacheError(f"--dtype must be float32 or float64, got {dtype!r}")
    c = PDMSCache(cache_dir)
    names = c.packing.metric_set.navsim_names
    out: Dict[str, Dict[str, np.ndarray]] = {}
    for toks, flags, ep in c.iter_shards():
        vals = c.packing.unpack(flags, ep, np.dtype(dtype))
        for r, t in enumerate(toks):
            out[t] = {names[m]: np.ascontiguousarray(vals[m][r]) for m in c.packing.metrics}
    atomic_write_bytes(out_path, pickle.dumps(out, protocol=4))
    return len(out)


def import_gtrs(
    pkl_path: str,
    anchors: Any,
    out_dir: str,
    shard_size: int = DEFAULT_SHARD_SIZE,
    scorer_version: str = "external:gtrs-pickle",
    metric_set: Any = None,
) -> BuildReport:
    """Import a GTRS/Hydra-MDP score pickle as a cache for ``anchors`` (N must match the arrays' length).

    metric_set ``v1.1`` (default): every token needs the six NAVSIM v1.1 metric names (others, e.g. v2's
    lane_keeping, are ignored). ``v2``: the eight NAVSIM v2 one-stage names (no_at_fault_collisions,
    drivable_area_compliance, driving_direction_compliance, traffic_light_compliance, ego_progress,
    time_to_collision_within_bound, lane_keeping, history_comfort; a two_frame_extended_comfort or pdm_score entry is
    ignored: the cache derives the EPDMS). A token whose entry is malformed or whose values fall outside their sets
    is recorded as failed with the reason.
    """
    import time

    t0 = time.perf_counter()
    a = as_anchors(anchors)
    data = restricted_load(pkl_path)
    if not isinstance(data, dict) or not data:
        raise CacheError(
            f"{pkl_path}: expected a non-empty dict token -> {{metric_name: array}}, got {type(data).__name__}"
        )
    bad_keys = [k for k in data if not isinstance(k, str)]
    if bad_keys:
        raise CacheError(f"{pkl_path}: tokens must be strings, found {type(bad_keys[0]).__name__} {bad_keys[0]!r}")
    plan = plan_shards(data.keys(), shard_size)
    tokens = [t for ch in plan for t in ch]
    packing = packing_for(metric_set)
    header = make_header(a, scorer_version, tokens, shard_size, "gtrs-pickle", metric_set=packing.metric_set.name)
    with CacheWriter(out_dir, header, plan) as w:
        pending = w.pending()
        report = BuildReport(
            out_dir,
            len(tokens),
            a.num,
            len(plan),
            scorer_version,
            resumed=w.resumed,
            shards_skipped=len(plan) - len(pending),
        )
        for sid in pending:
            res: Dict[str, Any] = {}
            for t in plan[sid]:
                res[t] = _pack_entry(data[t], a.num, packing)
                report.scenes_scored += 1
            w.commit(sid, res)
            report.shards_built += 1
        report.failed = w.failed()
    report.seconds = time.perf_counter() - t0
    return report


def _pack_entry(entry: Any, n: int, packing: Packing = PACKING_V1_1):
    if not isinstance(entry, dict):
        return None, f"entry is {type(entry).__name__}, expected dict metric_name -> array"
    names = packing.metric_set.navsim_names
    missing = [names[m] for m in packing.metrics if names[m] not in entry]
    if missing:
        hint = ""
        for other in METRIC_SETS.values():  # the entry has another set's own names: say which set to import with
            own = [k for k in other.navsim_names.values() if k not in names.values()]
            if other is not packing.metric_set and own and any(k in entry for k in own):
                has = ", ".join(k for k in own if k in entry)
                hint = f" (a NAVSIM {other.name} {other.score_label} pickle: it has {has}; import with "
                hint += f"--metric-set {other.name})"
        return None, f"missing metric(s) {missing}{hint}"
    try:
        scores = {m: np.asarray(entry[names[m]]) for m in packing.metrics}
        for m, v in scores.items():
            if v.dtype.kind not in "fiub":
                raise PackError(f"{names[m]} has dtype {v.dtype}")
        return packing.pack(scores, n), None
    except PackError as e:
        return None, f"PackError: {e}"
