"""Build an anchor vocabulary by k-means over human trajectories, and write it with provenance.

``build_vocabulary`` clusters (M, 40, 3) 10 Hz trajectories (flattened to 120 dims; the heading column
scaled by ``heading_weight`` metres per radian before clustering and unscaled after) and returns the
(N, 40, 3) cluster centres -- the mean trajectory of each cluster, headings continuous.  Anchors are
ordered by decreasing cluster size (ties by the centre's index), so anchor 0 is the most common
behaviour and the order does not depend on the seeding order.

``write_vocabulary`` writes ``NAME.npy`` (float32, atomically) and the sidecar ``NAME.json``:
format, command, seed, data (source kind, path, counts), n, sampling, k-means statistics, the file
``sha256`` and the ``array_sha256`` (:func:`~.vocabulary.vocabulary_hash`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Dict, Optional

import numpy as np

from ..common.atomic import atomic_write_text
from .kmeans import KMeansResult, kmeans
from .vocabulary import SAMPLINGS, save_vocabulary, validate_vocabulary, vocabulary_hash

__all__ = ["VocabularyBuild", "build_vocabulary", "write_vocabulary", "sidecar_path"]

SIDECAR_FORMAT = "drivedpo-anchors"


@dataclass
class VocabularyBuild:
    """``vocabulary`` (N, T, 3) float64; ``counts`` (N,) cluster sizes; the raw :class:`KMeansResult`."""

    vocabulary: np.ndarray
    counts: np.ndarray
    result: KMeansResult


def build_vocabulary(
    trajectories: np.ndarray,
    n: int,
    *,
    seed: int = 0,
    max_iter: int = 50,
    tol: float = 1e-4,
    heading_weight: float = 1.0,
    num_poses: int = 40,
    n_local_trials: Optional[int] = None,
    verbose: bool = False,
) -> VocabularyBuild:
    """k-means anchors from ``trajectories`` (M, 40, 3) 10 Hz, ego frame.

    ``num_poses=8`` keeps poses 4, 9, ..., 39 (a 2 Hz vocabulary, clustered on those poses only).
    """
    trajs = np.asarray(trajectories, dtype=np.float64)
    if trajs.ndim != 3 or trajs.shape[1:] != (40, 3):
        raise ValueError(f"build_vocabulary: trajectories must be (M, 40, 3) at 10 Hz, got {trajs.shape}")
    if num_poses not in SAMPLINGS:
        raise ValueError(f"build_vocabulary: num_poses must be 40 or 8, got {num_poses}")
    if num_poses == 8:
        trajs = trajs[:, 4::5]
    if not heading_weight > 0:
        raise ValueError(f"build_vocabulary: heading_weight must be > 0, got {heading_weight}")
    t = trajs.shape[1]
    scale = np.array([1.0, 1.0, float(heading_weight)])
    X = (trajs * scale).reshape(len(trajs), t * 3)
    res = kmeans(X, int(n), seed=seed, max_iter=max_iter, tol=tol, n_local_trials=n_local_trials, verbose=verbose)
    centers = res.centers.reshape(int(n), t, 3) / scale
    counts = np.bincount(res.labels, minlength=int(n))
    order = np.lexsort((np.arange(int(n)), -counts))
    return VocabularyBuild(validate_vocabulary(centers[order]), counts[order], res)


def sidecar_path(npy_path: str) -> str:
    """``anchors/NAME.npy`` -> ``anchors/NAME.json``."""
    root, ext = os.path.splitext(npy_path)
    return (root if ext == ".npy" else npy_path) + ".json"


def write_vocabulary(out: str, build: VocabularyBuild, provenance: Dict[str, Any]) -> Dict[str, Any]:
    """Write ``out`` (.npy, float32) and its sidecar JSON atomically; returns the sidecar dict."""
    if not out.endswith(".npy"):
        raise ValueError(f"--out: the vocabulary file must end in .npy, got {out!r}")
    vocab32 = build.vocabulary.astype(np.float32)
    sha = save_vocabulary(out, vocab32)
    res = build.result
    t = vocab32.shape[1]
    meta: Dict[str, Any] = {
        "format": SIDECAR_FORMAT,
        "version": 1,
        "file": os.path.basename(out),
        **provenance,
        "n": int(vocab32.shape[0]),
        "shape": list(vocab32.shape),
        "dtype": "float32",
        "sampling": {"num_poses": int(t), "interval_length": SAMPLINGS[t], "time_horizon": 4.0},
        "frame": "ego rear axle at the current frame: x forward, y left [m], heading [rad]; "
        "pose k at t = (k + 1) * interval",
        "order": "anchors sorted by decreasing cluster size",
        "cluster_sizes": {
            "min": int(build.counts.min()),
            "median": float(np.median(build.counts)),
            "max": int(build.counts.max()),
        },
        "kmeans": {
            "seeding": f"k-means++, {res.n_local_trials} candidate(s) per step"
            + (" (greedy)" if res.n_local_trials > 1 else " (classic)"),
            "iterations": int(res.n_iter),
            "converged": bool(res.converged),
            "inertia": float(res.inertia),
            "reseeded_empty_clusters": int(res.n_reseeded),
        },
        "sha256": sha,
        "array_sha256": vocabulary_hash(vocab32),
    }
    atomic_write_text(sidecar_path(out), json.dumps(meta, indent=1, sort_keys=False) + "\n")
    return meta
