"""Trajectory-anchor vocabularies: k-means builder, loading/validation, resampling.

Public API::

    load_vocabulary(path) -> (N, T, 3) float64     validate_vocabulary, save_vocabulary, VocabularyError
    interval_of(vocab) -> 0.1 | 0.5                 sampling_of(vocab) -> TrajectorySampling
    to_2hz(vocab) -> (N, 8, 3)                      vocabulary_hash(vocab), file_sha256(path)
    default_vocabulary_path(), resolve_vocabulary_path(path_or_None)
    kmeans(X, k, seed=...) -> KMeansResult          kmeans_plusplus, assign
    build_vocabulary(trajs, n, seed=...), write_vocabulary(out, build, provenance)
    trajectories_from_scenes(dir), trajectories_from_navsim_logs(dir), human_trajectory_10hz(metric)
    resample_poses, interpolation_matrix
    cli.register(subparsers)                       ``drivedpo anchors build|info``

Frames: poses are (x [m], y [m], heading [rad]) of the rear axle in the current ego frame (x forward,
y left); pose k is at t = (k + 1) * interval.
"""

from .build import VocabularyBuild, build_vocabulary, sidecar_path, write_vocabulary
from .kmeans import KMeansResult, assign, kmeans, kmeans_plusplus
from .resample import interpolation_matrix, resample_poses, unwrap_headings, wrap_angle
from .trajectories import (
    HumanTrajectories,
    global_to_ego,
    human_trajectory_10hz,
    trajectories_from_navsim_logs,
    trajectories_from_scenes,
)
from .vocabulary import (
    DEFAULT_VOCABULARY_NAME,
    SAMPLINGS,
    VocabularyError,
    default_vocabulary_path,
    file_sha256,
    interval_of,
    load_vocabulary,
    resolve_vocabulary_path,
    sampling_of,
    save_vocabulary,
    shipped_vocabulary_path,
    to_2hz,
    validate_vocabulary,
    vocabulary_hash,
)

__all__ = [
    "DEFAULT_VOCABULARY_NAME",
    "SAMPLINGS",
    "VocabularyError",
    "HumanTrajectories",
    "KMeansResult",
    "VocabularyBuild",
    "assign",
    "build_vocabulary",
    "default_vocabulary_path",
    "file_sha256",
    "global_to_ego",
    "human_trajectory_10hz",
    "interpolation_matrix",
    "interval_of",
    "kmeans",
    "kmeans_plusplus",
    "load_vocabulary",
    "shipped_vocabulary_path",
    "resample_poses",
    "resolve_vocabulary_path",
    "sampling_of",
    "save_vocabulary",
    "sidecar_path",
    "to_2hz",
    "trajectories_from_navsim_logs",
    "trajectories_from_scenes",
    "unwrap_headings",
    "validate_vocabulary",
    "vocabulary_hash",
    "wrap_angle",
    "write_vocabulary",
]
