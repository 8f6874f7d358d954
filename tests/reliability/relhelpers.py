"""Shared inputs of the reliability tests (importable as a plain module from tests/reliability)."""

from __future__ import annotations

import os

import numpy as np

from fault_injection import FAKE  # noqa: F401  (the fake scorer by name, tests/fault_injection.py)


def suite_and_anchors(d, n: int) -> dict:
    """``n`` synthetic scenes (seed 3) under ``d/scenes`` and 64 anchors of the shipped vocabulary."""
    from navsim_drivedpo.anchors.vocabulary import shipped_vocabulary_path
    from navsim_drivedpo.synthetic.generator import generate_suite

    scenes = os.path.join(str(d), "scenes")
    generate_suite(scenes, n, seed=3, progress=False)
    anchors = os.path.join(str(d), "anchors.npy")
    np.save(anchors, np.load(shipped_vocabulary_path())[::4])
    return {"dir": d, "scenes": scenes, "anchors": anchors}
