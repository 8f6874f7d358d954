"""Agent checkpoints: our own format, and NAVSIM / Lightning ones, always loaded with ``weights_only=True``.

Our format (:func:`save_agent_checkpoint`): ``torch.save`` of a plain dict::

    {"format": "drivedpo-agent", "version": 1,
     "state_dict": {name: tensor},          # the agent's state dict (CPU tensors)
     "config": {...},                       # DriveDPOModelConfig.to_dict()
     "vocabulary_sha256": "<hex>",          # anchors.vocabulary.vocabulary_hash of the anchors
     "vocabulary_hash_definition": "sha256(ascii 'N,T,3;' + little-endian float64 C-order bytes)",
     "loss": "distill" | "dpo" | "score"}

``vocabulary_sha256`` is THE vocabulary identity, the same value as a PDMS cache header's ``anchors.sha256``
(:func:`navsim_drivedpo.anchors.vocabulary.vocabulary_hash`); readers compare it with
``anchors.vocabulary.hash_matches``.

Only tensors, dicts, lists, tuples, strings, numbers, bools and None: ``torch.load(weights_only=True)``
reads it.  NAVSIM / Lightning checkpoints (``{"state_dict": {"agent.<name>": tensor}, ...}``) and bare
state dicts are accepted too: :func:`read_state_dict` takes ``["state_dict"]`` when present and strips
a leading ``agent.`` from every key.
"""

from __future__ import annotations

import os
from typing import Any, Dict, Tuple

import torch

from ..common.atomic import atomic_write_with

__all__ = ["CHECKPOINT_FORMAT", "save_agent_checkpoint", "read_checkpoint", "read_state_dict", "strip_prefix"]

CHECKPOINT_FORMAT = "drivedpo-agent"


def strip_prefix(state_dict: Dict[str, Any], prefix: str = "agent.") -> Dict[str, Any]:
    """Remove ``prefix`` from the start of every key that has it (Lightning's ``AgentLightningModule``
    stores the agent as ``self.agent``)."""
    return {(k[len(prefix) :] if k.startswith(prefix) else k): v for k, v in state_dict.items()}


def read_checkpoint(path: str) -> Dict[str, Any]:
    """``torch.load(path, weights_only=True, map_location="cpu")`` with a clear error message."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: checkpoint not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - pickle.UnpicklingError and friends
        raise ValueError(
            f"{path}: cannot be read with torch.load(weights_only=True) ({type(e).__name__}: {e}). "
            "Only tensors and plain containers are loaded; re-save its state dict, e.g. "
            "torch.save({'state_dict': ckpt['state_dict']}, path)"
        ) from None
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: a checkpoint must be a dict, got {type(obj).__name__}")
    return obj


def read_state_dict(path: str) -> Tuple[Dict[str, torch.Tensor], Dict[str, Any]]:
    """``(state_dict with 'agent.' stripped, metadata)``; metadata = the other top-level entries of our
    format (``config``, ``vocabulary_sha256``, ``loss``, ...), empty for foreign checkpoints."""
    obj = read_checkpoint(path)
    if "state_dict" in obj and isinstance(obj["state_dict"], dict):
        sd = obj["state_dict"]
        meta = {k: v for k, v in obj.items() if k != "state_dict"} if obj.get("format") == CHECKPOINT_FORMAT else {}
    else:
        sd, meta = obj, {}
    bad = [k for k, v in sd.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise ValueError(f"{path}: state dict entries are not tensors: {bad[:5]}")
    return strip_prefix(sd), meta


def save_agent_checkpoint(path: str, state_dict: Dict[str, torch.Tensor], **meta: Any) -> None:
    """Atomically write our checkpoint format (see the module docstring)."""
    if meta.get("vocabulary_sha256"):
        from ..anchors.vocabulary import VOCABULARY_HASH_DEFINITION

        meta.setdefault("vocabulary_hash_definition", VOCABULARY_HASH_DEFINITION)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": 1,
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        **meta,
    }
    atomic_write_with(path, lambda fh: torch.save(payload, fh))
