"""Helpers shared by evaluation and submission: agent loading, scene selection, the scorer, atomic writes."""

from __future__ import annotations

import json
import os

from ..common.atomic import atomic_write_bytes, atomic_write_text  # noqa: F401  (re-exported)
from dataclasses import dataclass
from typing import Any, Iterable, List, Optional, Sequence, Union

from ..scenes.io import MANIFEST_NAME, SCENE_SUFFIX, TWO_STAGE_DIR, list_scene_files

__all__ = [
    "BUILTIN_AGENTS",
    "AgentUnavailable",
    "SceneEntry",
    "load_agent",
    "select_scenes",
    "token_of_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "read_token_file",
    "resolve_scorer",
    "traffic_of",
]

BUILTIN_AGENTS = ("constant_velocity", "human", "pdm_closed")


def resolve_scorer(scorer: Any = None, metric_set: Any = None, traffic: str = "non_reactive") -> Any:
    """The scorer object an evaluation scores with (``scoring.scorer.Scorer``: ``metric_set``, ``version``,
    ``score``). ``scorer``: a scorer object (returned as it is), a metric-set name (``"v1.1"`` / ``"v2"``) or None;
    None takes ``metric_set`` (default v1.1) and ``traffic`` (v2: ``"non_reactive"`` log replay or ``"reactive"``)
    through ``scoring.scene_scorer.get_scorer``. A scorer object whose ``metric_set`` contradicts a given
    ``metric_set`` is a ValueError."""
    from ..scoring.metric_sets import get_metric_set
    from ..scoring.scene_scorer import get_scorer

    if scorer is None or isinstance(scorer, str):
        return get_scorer(scorer if isinstance(scorer, str) else metric_set, traffic)
    for attr in ("metric_set", "version", "score"):
        if not hasattr(scorer, attr):
            raise TypeError(f"scorer: {type(scorer).__name__} has no '{attr}' (expected a scoring.scorer.Scorer)")
    if metric_set is not None and get_metric_set(metric_set).name != scorer.metric_set:
        raise ValueError(f"scorer: {scorer!r} scores metric set {scorer.metric_set!r}, not {metric_set!r}")
    return scorer


def traffic_of(scorer: Any) -> str:
    """``"reactive"`` for a scorer whose calls take the scene's lane graph (the IDM traffic drives on it),
    else ``"non_reactive"`` (log replay)."""
    return "reactive" if "lane_graph" in tuple(getattr(scorer, "options", ())) else "non_reactive"


class AgentUnavailable(ValueError):
    """A builtin agent whose implementation is not installed (e.g. PDM-Closed); a ValueError so that the CLI
    reports it as a usage error."""


def load_agent(spec: str, checkpoint: Optional[str] = None, **overrides: Any) -> Any:
    """An agent from a builtin name (``constant_velocity``, ``human``, ``pdm_closed``) or an agent YAML.

    A YAML goes through :func:`navsim_drivedpo.agent.config_loading.agent_from_yaml`; ``checkpoint`` sets its
    ``checkpoint_path`` (loaded by ``initialize()``). Builtins take no checkpoint.
    """
    if spec in BUILTIN_AGENTS:
        if checkpoint:
            raise ValueError(f"--checkpoint: the builtin agent '{spec}' takes no checkpoint")
        if spec == "constant_velocity":
            from ..agent.baselines import ConstantVelocityAgent

            return ConstantVelocityAgent(**overrides)
        if spec == "human":
            from ..agent.baselines import HumanAgent

            return HumanAgent(**overrides)
        try:
            from ..agent.pdm_closed_agent import PDMClosedAgent  # type: ignore
        except ImportError as e:
            raise AgentUnavailable(
                f"pdm_closed: navsim_drivedpo.agent.pdm_closed_agent.PDMClosedAgent is not available ({e})"
            ) from None
        return PDMClosedAgent(**overrides)  # a MetricSceneAgent (navsim_drivedpo.agent.protocol)
    if not os.path.isfile(spec):
        raise FileNotFoundError(
            f"--agent: '{spec}' is neither a builtin agent ({', '.join(BUILTIN_AGENTS)}) nor an agent YAML file"
        )
    from ..agent.config_loading import agent_from_yaml

    if checkpoint:
        if not os.path.isfile(checkpoint):
            raise FileNotFoundError(f"--checkpoint: {checkpoint} not found")
        overrides["checkpoint_path"] = checkpoint
    return agent_from_yaml(spec, **overrides)


@dataclass
class SceneEntry:
    path: str
    token: str
    family: Optional[str] = None
    split: Optional[str] = None


def token_of_path(path: str) -> str:
    b = os.path.basename(path)
    return b[: -len(SCENE_SUFFIX)] if b.endswith(SCENE_SUFFIX) else os.path.splitext(b)[0]


def _split_of_rel(rel: str) -> Optional[str]:
    parts = rel.replace("\\", "/").split("/")
    return parts[0] if len(parts) > 1 else None


def select_scenes(
    scenes: Union[str, Sequence[str]], split: Optional[str] = None, include_two_stage: bool = False
) -> List[SceneEntry]:
    """The scene files to evaluate, sorted by token.

    ``scenes`` is a directory (its ``manifest.json`` gives token / family / split per file; files not in the
    manifest get their split from the first sub-folder, as ``generate_suite`` lays them out) or a list of
    ``*.scene.npz`` paths (split from the parent folder name). ``split`` keeps only that split. The extra frames
    of a two-stage suite (split ``two_stage``: previous and second-stage frames, ``scenes generate --two-stage``)
    are left out unless ``include_two_stage`` or ``split="two_stage"``: a one-stage evaluation, a cache or a
    submission of the directory sees the suite's own scenes only.
    """
    entries: List[SceneEntry] = []
    if isinstance(scenes, (str, os.PathLike)):
        d = os.fspath(scenes)
        if not os.path.isdir(d):
            raise FileNotFoundError(f"--scenes: {d} is not a directory")
        seen = set()
        mpath = os.path.join(d, MANIFEST_NAME)
        if os.path.isfile(mpath):
            with open(mpath) as fh:
                manifest = json.load(fh)
            for e in manifest.get("scenes", []):
                p = os.path.normpath(os.path.join(d, e["file"]))
                seen.add(p)
                entries.append(SceneEntry(p, str(e["token"]), e.get("family"), e.get("split")))
        for p in list_scene_files(d, include_two_stage=include_two_stage):
            p = os.path.normpath(p)
            if p not in seen:
                entries.append(SceneEntry(p, token_of_path(p), None, _split_of_rel(os.path.relpath(p, d))))
    else:
        for p in scenes:
            entries.append(
                SceneEntry(
                    os.fspath(p), token_of_path(p), None, os.path.basename(os.path.dirname(os.path.abspath(p))) or None
                )
            )
    if split is not None:
        entries = [e for e in entries if e.split == split]
    elif not include_two_stage:
        entries = [e for e in entries if e.split != TWO_STAGE_DIR]
    entries.sort(key=lambda e: e.token)
    return entries


def read_token_file(path: str) -> List[str]:
    """Tokens, one per line (blank lines and ``#`` comments ignored)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"--split-tokens: {path} not found")
    out = []
    with open(path) as fh:
        for line in fh:
            t = line.split("#", 1)[0].strip()
            if t:
                out.append(t)
    return out


def duplicates(items: Iterable[str]) -> List[str]:
    seen, dup = set(), []
    for x in items:
        if x in seen and x not in dup:
            dup.append(x)
        seen.add(x)
    return dup
