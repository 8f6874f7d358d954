"""The trainer's resumable state and logs: atomic ``torch.save``, the RNG states of torch / numpy / python and of
the DPO sampler, the append-only JSONL logs (trimmed to the restored step on resume) and the choice of the
training state to resume from."""

from __future__ import annotations

import json
import os
import random
from typing import Any, Dict, Optional

import numpy as np
import torch

from ..common.atomic import atomic_write_text, atomic_write_with


def atomic_torch_save(obj: Any, path: str) -> None:
    atomic_write_with(path, lambda fh: torch.save(obj, fh))


def rng_state(agent) -> Dict[str, Any]:
    objective = getattr(agent, "objective", None)  # agent.objectives.Objective: its own generator (DPO), else None
    name, keys, pos, has_gauss, gauss = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": json.dumps([name, keys.tolist(), int(pos), int(has_gauss), float(gauss)]),
        "python": json.dumps(random.getstate()[1]),
        "dpo_generator": objective.rng_state() if objective is not None else None,
    }


def set_rng_state(agent, st: Dict[str, Any]) -> None:
    torch.set_rng_state(st["torch"])
    name, keys, pos, has_gauss, gauss = json.loads(st["numpy"])
    np.random.set_state((name, np.array(keys, dtype=np.uint32), pos, has_gauss, gauss))
    random.setstate((3, tuple(json.loads(st["python"])), None))
    objective = getattr(agent, "objective", None)
    if objective is not None:
        objective.set_rng_state(st.get("dpo_generator"))


class MetricsLog:
    """Append-only JSONL log; on resume, lines past the restored step are dropped (a killed epoch)."""

    def __init__(self, path: str, keep_until_step: Optional[int] = None):
        self.path = path
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if keep_until_step is not None and os.path.exists(path):
            kept = []
            with open(path) as fh:
                for line in fh:
                    try:
                        rec = json.loads(line)
                    except json.JSONDecodeError:
                        break  # torn last line of a killed run
                    if rec.get("step", -1) <= keep_until_step:
                        kept.append(line if line.endswith("\n") else line + "\n")
            atomic_write_text(path, "".join(kept))
        elif keep_until_step is None and os.path.exists(path):
            os.unlink(path)

    def write(self, rec: Dict[str, Any]) -> None:
        with open(self.path, "a") as fh:
            fh.write(json.dumps(rec) + "\n")


def load_resume_state(out: str, last: str):
    """``(state, path)`` to resume from: ``state_last.pt``, or -- when that file is damaged (truncated, zeroed,
    not a torch file) -- the newest ``state_epochNNN.pt`` beside it that loads (the trainer keeps the last two).
    Raises ``ValueError`` naming every file tried when none loads."""
    candidates = [last] + sorted(
        (os.path.join(out, f) for f in os.listdir(out) if f.startswith("state_epoch") and f.endswith(".pt")),
        reverse=True,
    )
    problems = []
    for path in candidates:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # zipfile / unpickling / EOF errors of a damaged file: try the next one
            problems.append(f"{path}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
            continue
        if not isinstance(state, dict) or "epoch" not in state or "agent" not in state:
            problems.append(f"{path}: not a training state (no 'epoch' / 'agent')")
            continue
        if problems:
            print(f"[train] resume: {'; '.join(problems)}; resuming from {path} (epoch {int(state['epoch']) + 1})")
        return state, path
    raise ValueError("resume: no training state loads (pass --force to train afresh): " + "; ".join(problems))


def plain(x):
    return json.loads(json.dumps(x, default=str))
