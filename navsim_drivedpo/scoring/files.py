"""File-level scoring (``drivedpo score``): a scene file and a candidate ``.npy`` in, a score ``.npz`` out."""

from __future__ import annotations

from typing import Tuple

from .metric_sets import SCORE_COLUMN, V1_1

#: arrays of the score file, one value per candidate (plus a scalar ``seconds``)
SCORE_FILE_KEYS: Tuple[str, ...] = V1_1.names + (SCORE_COLUMN, "progress_raw")


#: the largest candidate file read (8192 anchors x 40 poses x 3 in float64 is 7.9 MB)
MAX_CANDIDATES_BYTES = 1 << 30


def load_candidates(path: str):
    """An (N, T, 3) candidate array from a single ``.npy`` file (no pickles): a regular file of at most
    :data:`MAX_CANDIDATES_BYTES` whose npy header matches its size (checked before the array is allocated)."""
    from ..common.bounded_io import load_npy

    arr = load_npy(path, MAX_CANDIDATES_BYTES, lambda reason: ValueError(f"{path}: cannot read candidates ({reason})"))
    if not hasattr(arr, "shape"):
        raise ValueError(f"{path}: expected a single .npy array of shape (N, T, 3)")
    return arr


def save_scores(path: str, res) -> None:
    """Write a :class:`~.pdm_scorer.PDMScores` as ``.npz`` (:data:`SCORE_FILE_KEYS` and ``seconds``), atomically."""
    import numpy as np

    from ..common.atomic import atomic_save_npz

    atomic_save_npz(path, **{k: getattr(res, k) for k in SCORE_FILE_KEYS}, seconds=np.float64(res.seconds))


def score_files(scene_path: str, candidates_path: str, interval_s: float, out_path: str, force: bool = True):
    """Score the candidates of ``candidates_path`` on the scene of ``scene_path`` (``*.scene.npz`` or pdm-scene/1
    JSON) and write the score file ``out_path``. Returns ``(scene, num_candidates, PDMScores)``.

    ``out_path`` naming the scene or the candidates is always refused; an existing ``out_path`` only with
    ``force`` (``drivedpo score`` passes ``--force``, default False there). Checked before anything is read."""
    from ..common.outputs import check_output
    from ..scenes.scene_json import load_metric_scene
    from .pdm_scorer import score_candidates

    check_output(out_path, (scene_path, candidates_path), force=force)
    scene = load_metric_scene(scene_path)
    cands = load_candidates(candidates_path)
    try:
        res = score_candidates(scene, cands, interval_s)
    except ValueError as e:
        raise ValueError(f"{candidates_path}: {e}") from None
    save_scores(out_path, res)
    return scene, len(cands), res
