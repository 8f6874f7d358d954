"""Deterministic k-means (k-means++ seeding + Lloyd iterations), numpy only, sized for anchor vocabularies.

Built for e.g. 100k trajectories x 8192 clusters x 120 dims (40 poses x (x, y, heading)) on a
small CPU:

* squared distances use ``||x||^2 - 2 x.c + ||c||^2`` with float32 matrix products, in row chunks of
  at most ``chunk_elems`` distance entries (default 16 M, 64 MB), so memory stays bounded;
  ``||x||^2`` is a per-row constant and is added only to the minimum;
* seeding is k-means++ (Arthur & Vassilvitskii 2007); with ``n_local_trials`` > 1 candidates per step
  it is the greedy variant of scikit-learn (the candidate that lowers the potential most wins; the
  default for small problems), with 1 the classic one (the default for large problems, see
  :func:`kmeans_plusplus`);
* Lloyd runs for at most ``max_iter`` iterations and stops early when the total squared centre shift
  is at most ``tol * mean per-dimension variance`` (scikit-learn's rule) or the assignment is stable;
* centre sums are accumulated in float64 (``np.bincount`` per dimension);
* an empty cluster is re-seeded deterministically with the point farthest from its current centre
  (the farthest points, in decreasing distance, ties by index, one per empty cluster).

All randomness comes from ``np.random.default_rng(seed)``: the same data, k and seed give the same
centres (bit-identical on the same machine and BLAS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

__all__ = ["KMeansResult", "kmeans", "kmeans_plusplus", "assign", "default_local_trials"]


@dataclass
class KMeansResult:
    """centers (k, D) float64; labels (M,) int64; inertia = sum of squared distances to the centre;
    n_iter Lloyd iterations run; converged = stopped by the tolerance / stable assignment;
    n_reseeded = empty clusters re-seeded over the run; n_local_trials = k-means++ candidates per
    step (0 when ``init`` was given)."""

    centers: np.ndarray
    labels: np.ndarray
    inertia: float
    n_iter: int
    converged: bool
    n_reseeded: int
    n_local_trials: int = 0


def default_local_trials(m: int, k: int) -> int:
    """Greedy ``2 + int(ln k)`` candidates when M * k <= 5e7, else 1 (classic k-means++)."""
    return 2 + int(math.log(k)) if m * k <= GREEDY_SEEDING_MAX_WORK else 1


def _row_chunk(k: int, chunk_elems: int) -> int:
    return max(1, int(chunk_elems) // max(1, k))


def assign(
    X: np.ndarray, centers: np.ndarray, *, x_sq: Optional[np.ndarray] = None, chunk_elems: int = 1 << 24
) -> Tuple[np.ndarray, np.ndarray]:
    """Nearest centre of every row: ``(labels (M,) int64, squared distance (M,) float32)``.

    ``X`` (M, D) and ``centers`` (k, D) are used as float32; the distance is clamped at 0.
    """
    X = np.ascontiguousarray(X, dtype=np.float32)
    C = np.ascontiguousarray(centers, dtype=np.float32)
    if x_sq is None:
        x_sq = np.einsum("ij,ij->i", X, X)
    c_sq = np.einsum("ij,ij->i", C, C)
    m = X.shape[0]
    labels = np.empty(m, dtype=np.int64)
    dist = np.empty(m, dtype=np.float32)
    step = _row_chunk(C.shape[0], chunk_elems)
    Ct = np.ascontiguousarray(C.T)
    for s in range(0, m, step):
        e = min(m, s + step)
        d = X[s:e] @ Ct  # (c, k)
        d *= -2.0
        d += c_sq[None, :]
        idx = np.argmin(d, axis=1)
        labels[s:e] = idx
        dist[s:e] = np.maximum(d[np.arange(e - s), idx] + x_sq[s:e], 0.0)
    return labels, dist


def _sq_dist_to(X: np.ndarray, x_sq: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(M, t) squared distances of every row to the t rows of ``c`` (float32, clamped at 0)."""
    c = np.atleast_2d(c).astype(np.float32)
    d = (X @ c[0])[:, None] if c.shape[0] == 1 else X @ c.T  # matrix-vector product for one candidate
    d *= -2.0
    d += x_sq[:, None]
    d += np.einsum("ij,ij->i", c, c)[None, :]
    np.maximum(d, 0.0, out=d)
    return d


#: above this many (samples x clusters), the default seeding is classic k-means++ (1 candidate per step)
GREEDY_SEEDING_MAX_WORK = 50_000_000


def kmeans_plusplus(
    X: np.ndarray,
    k: int,
    rng: np.random.Generator,
    *,
    n_local_trials: Optional[int] = None,
    x_sq: Optional[np.ndarray] = None,
) -> np.ndarray:
    """k-means++ seeding; returns the (k,) int64 row indices of the initial centres.

    ``n_local_trials`` candidates are drawn with probability proportional to D^2 at every step; the one that
    lowers the potential sum(D^2) most is kept (1 = classic k-means++).  Default: the greedy
    ``2 + int(ln k)`` when M * k <= 5e7, else 1 -- one matrix-vector product per step keeps
    100k samples x 8192 clusters x 120 dims to about 1.5 min on 2 cores.
    Raises ``ValueError`` when the data has fewer than k distinct rows.
    """
    X = np.ascontiguousarray(X, dtype=np.float32)
    m = X.shape[0]
    if not 1 <= k <= m:
        raise ValueError(f"k-means: k={k} clusters need 1 <= k <= {m} (the number of samples)")
    if n_local_trials is None:
        n_local_trials = default_local_trials(m, k)
    n_local_trials = max(1, int(n_local_trials))
    if x_sq is None:
        x_sq = np.einsum("ij,ij->i", X, X)
    centers = np.empty(k, dtype=np.int64)
    centers[0] = int(rng.integers(m))
    closest = _sq_dist_to(X, x_sq, X[centers[0]])[:, 0]
    closest[centers[0]] = 0.0
    for c in range(1, k):
        cum = np.cumsum(closest, dtype=np.float64)
        total = float(cum[-1])
        if not total > 0.0:
            raise ValueError(f"k-means: the data has only {c} distinct samples, fewer than k={k} clusters")
        r = rng.random(n_local_trials) * total
        cand = np.minimum(np.searchsorted(cum, r, side="right"), m - 1)
        # never pick a zero-weight row (a duplicate of a centre) through rounding of the cumulative sum
        zero = closest[cand] <= 0.0
        if zero.any():
            pos = np.flatnonzero(closest > 0.0)
            cand[zero] = pos[np.minimum(np.searchsorted(pos, cand[zero]), len(pos) - 1)]
        d = _sq_dist_to(X, x_sq, X[cand])  # (M, t) float32
        np.minimum(d, closest[:, None], out=d)
        d[cand, np.arange(len(cand))] = 0.0
        best = 0 if len(cand) == 1 else int(np.argmin(np.ascontiguousarray(d.T).sum(axis=1, dtype=np.float64)))
        centers[c] = cand[best]
        closest = np.ascontiguousarray(d[:, best])
    return centers


def kmeans(
    X: np.ndarray,
    k: int,
    *,
    seed: int = 0,
    max_iter: int = 50,
    tol: float = 1e-4,
    n_local_trials: Optional[int] = None,
    chunk_elems: int = 1 << 24,
    init: Optional[np.ndarray] = None,
    verbose: bool = False,
) -> KMeansResult:
    """Cluster the rows of ``X`` (M, D) into ``k`` centres.

    Args:
        X: (M, D) data (any float dtype; distances in float32, centre means in float64).
        k: number of clusters (1 <= k <= number of distinct rows).
        seed: seed of ``np.random.default_rng`` (k-means++ draws).
        max_iter: maximum number of Lloyd iterations (0 = seeding only).
        tol: early stop when sum ||c_new - c_old||^2 <= tol * mean(var(X, axis=0)).
        n_local_trials: k-means++ candidates per step (see :func:`kmeans_plusplus`).
        chunk_elems: maximum number of distance entries held at once.
        init: optional (k, D) initial centres (skips the seeding).
        verbose: print one line per iteration.
    """
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[0] < 1 or X.shape[1] < 1:
        raise ValueError(f"k-means: X must be a non-empty (M, D) array, got shape {X.shape}")
    if not np.isfinite(X).all():
        raise ValueError("k-means: X contains non-finite values")
    X32 = np.ascontiguousarray(X, dtype=np.float32)
    X64 = np.asarray(X, dtype=np.float64)
    m, dim = X32.shape
    x_sq = np.einsum("ij,ij->i", X32, X32)
    rng = np.random.default_rng(seed)
    trials = 0
    if init is not None:
        centers = np.array(init, dtype=np.float64)
        if centers.shape != (k, dim):
            raise ValueError(f"k-means: init must have shape {(k, dim)}, got {centers.shape}")
    else:
        trials = max(1, int(n_local_trials)) if n_local_trials is not None else default_local_trials(m, k)
        centers = X64[kmeans_plusplus(X32, k, rng, n_local_trials=trials, x_sq=x_sq)].copy()
    tol_abs = float(tol) * float(np.mean(np.var(X64, axis=0)))
    labels, dist = assign(X32, centers, x_sq=x_sq, chunk_elems=chunk_elems)
    converged = False
    n_iter = 0
    n_reseeded = 0
    for it in range(int(max_iter)):
        n_iter = it + 1
        new, empty = _update_centers(X64, labels, dist, centers)
        n_reseeded += len(empty)
        shift = float(((new - centers) ** 2).sum())
        centers = new
        new_labels, dist = assign(X32, centers, x_sq=x_sq, chunk_elems=chunk_elems)
        stable = len(empty) == 0 and np.array_equal(new_labels, labels)
        labels = new_labels
        if verbose:
            print(
                f"k-means iter {n_iter}: inertia {float(dist.sum(dtype=np.float64)):.6g}, shift {shift:.3g}, "
                f"empty {len(empty)}"
            )
        if stable or (len(empty) == 0 and shift <= tol_abs):
            converged = True
            break
    return KMeansResult(
        centers=centers,
        labels=labels,
        inertia=float(dist.sum(dtype=np.float64)),
        n_iter=n_iter,
        converged=converged,
        n_reseeded=n_reseeded,
        n_local_trials=trials,
    )


def _update_centers(X64: np.ndarray, labels: np.ndarray, dist: np.ndarray, centers: np.ndarray) -> tuple:
    """One Lloyd update: ``(new centres (k, D) float64, indices of the empty clusters)``; each centre is the
    mean of its rows, an empty cluster is reseeded at the rows farthest from their centres (ties by index)."""
    k, dim = centers.shape
    m = X64.shape[0]
    counts = np.bincount(labels, minlength=k)
    sums = np.stack([np.bincount(labels, weights=X64[:, j], minlength=k) for j in range(dim)], axis=1)
    new = centers.copy()
    filled = counts > 0
    new[filled] = sums[filled] / counts[filled, None]
    empty = np.flatnonzero(~filled)
    if len(empty):
        order = np.lexsort((np.arange(m), -dist.astype(np.float64)))  # farthest first, ties by index
        new[empty] = X64[order[: len(empty)]]
    return new, empty
