"""Per-anchor PDMS caches: build (local processes or Ray), verify, stats, a memory-mapped loader, GTRS interop.

Format: docs/cache_format.md. Public API::

    build_cache(out_dir, anchors, scenes_dir=... | navsim_metric_cache=..., workers=1, ray=False, score_fn=None)
    PDMSCache(dir).get(token) -> {nc, dac, ddc, ep, ttc, c, pdms: (N,) arrays}
    open_verified(dir, anchors=None, scene_files=None) -> PDMSCache (scorer version, vocabulary, scene hashes)
    verify_cache(dir, scenes_dir=None) -> [problems];  cache_stats(dir) -> dict
    export_gtrs(dir, out_pkl);  import_gtrs(pkl, anchors, out_dir);  restricted_load(pkl)
"""

from ..common.lazy import lazy_exports
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the same names, for type checkers and the layer test
    from .builder import BuildReport, build_cache
    from .scorers import resolve_scorer
    from .format import (
        BYTES_PER_ANCHOR,
        FORMAT_NAME,
        FORMAT_VERSION,
        METRICS,
        NAVSIM_METRIC_NAMES,
        Anchors,
        CacheCorruptError,
        CacheError,
        PackError,
        load_anchors,
        pdms,
        vocab_hash,
    )
    from .gtrs import RestrictedUnpickler, UnsafePickleError, export_gtrs, import_gtrs, restricted_load
    from .loader import CacheStaleError, PDMSCache, open_verified
    from .verify import cache_stats, verify_cache

#: public name -> module that defines it, imported on first access (:func:`__getattr__`)
_LAZY = {
    "BuildReport": ".builder",
    "build_cache": ".builder",
    "resolve_scorer": ".scorers",
    "BYTES_PER_ANCHOR": ".format",
    "FORMAT_NAME": ".format",
    "FORMAT_VERSION": ".format",
    "METRICS": ".format",
    "NAVSIM_METRIC_NAMES": ".format",
    "Anchors": ".format",
    "CacheCorruptError": ".format",
    "CacheError": ".format",
    "PackError": ".format",
    "load_anchors": ".format",
    "pdms": ".format",
    "vocab_hash": ".format",
    "RestrictedUnpickler": ".gtrs",
    "UnsafePickleError": ".gtrs",
    "export_gtrs": ".gtrs",
    "import_gtrs": ".gtrs",
    "restricted_load": ".gtrs",
    "PDMSCache": ".loader",
    "CacheStaleError": ".loader",
    "open_verified": ".loader",
    "cache_stats": ".verify",
    "verify_cache": ".verify",
}

__all__ = [
    "BuildReport",
    "build_cache",
    "resolve_scorer",
    "BYTES_PER_ANCHOR",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "METRICS",
    "NAVSIM_METRIC_NAMES",
    "Anchors",
    "CacheCorruptError",
    "CacheError",
    "PackError",
    "load_anchors",
    "pdms",
    "vocab_hash",
    "RestrictedUnpickler",
    "UnsafePickleError",
    "export_gtrs",
    "import_gtrs",
    "restricted_load",
    "PDMSCache",
    "CacheStaleError",
    "open_verified",
    "cache_stats",
    "verify_cache",
]


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())  # PEP 562 (common/lazy.py)
