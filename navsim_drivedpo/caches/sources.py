"""Where the cache builder's scenes come from: our scene files or a NAVSIM v1.1 metric cache (through
``integrations.navsim_adapter``), as a :class:`SceneSource` (token -> picklable locator) and a per-process
:class:`SceneLoader` rebuilt from the source's picklable spec in every worker."""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping
from typing import Any, Dict, List, Optional, Sequence, Tuple

from .format import CacheError, sha256_file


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


class SceneLoader:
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
