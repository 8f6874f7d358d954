"""Several agents in one evaluation run (``drivedpo evaluate --agent A B ...``): one sub-folder each, missing ones
skipped."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

from .common import BUILTIN_AGENTS, AgentUnavailable, load_agent, resolve_scorer


@dataclass
class AgentsRun:
    """What :func:`evaluate_agents` did: agents evaluated, agents skipped (unavailable), agents with failed tokens."""

    evaluated: List[str]
    skipped: Dict[str, str]
    with_failures: List[str]


def evaluate_agents(
    specs: Sequence[str],
    scenes: str,
    out_dir: str,
    checkpoint: Optional[str] = None,
    split: Optional[str] = None,
    progress: bool = False,
    on_skip=None,
    metric_set: Optional[str] = None,
    two_stage: Optional[str] = None,
    traffic: Optional[str] = None,
) -> AgentsRun:
    """Evaluate several agents (builtin names or YAMLs) on ``scenes``: one sub-folder of ``out_dir`` each (named after
    the builtin or the YAML file), or ``out_dir`` itself for one agent. An unavailable agent is skipped (reported
    through ``on_skip(spec, error)``); the others still run. ``two_stage``: a mapping file, NAVSIM v2's two-stage
    evaluation (:func:`~.evaluate_two_stage.evaluate_two_stage`, ``traffic`` reactive by default) instead. The
    scorer object is chosen once here from ``metric_set`` / ``traffic`` (:func:`~.common.resolve_scorer`)."""
    from .evaluate import evaluate_agent
    from .evaluate_two_stage import evaluate_two_stage, two_stage_scorer

    if two_stage:
        scorer, _ = two_stage_scorer(None, traffic or "reactive")
    else:
        scorer = resolve_scorer(None, metric_set)

    specs = list(specs)
    if checkpoint and len(specs) > 1:
        raise ValueError("--checkpoint applies to one --agent; evaluate several agents in separate runs")
    run = AgentsRun([], {}, [])
    for spec in specs:
        name = spec if spec in BUILTIN_AGENTS else os.path.splitext(os.path.basename(spec))[0]
        out = out_dir if len(specs) == 1 else os.path.join(out_dir, name)
        try:
            agent = load_agent(spec, checkpoint)
        except AgentUnavailable as e:
            run.skipped[spec] = str(e)
            if on_skip is not None:
                on_skip(spec, e)
            continue
        if two_stage:
            df = evaluate_two_stage(agent, scenes, two_stage, out, split=split, progress=progress, scorer=scorer)
        else:
            df = evaluate_agent(agent, scenes, out, split=split, progress=progress, verbose=True, scorer=scorer)
        run.evaluated.append(spec)
        if df.attrs.get("failures"):
            run.with_failures.append(spec)
    return run
