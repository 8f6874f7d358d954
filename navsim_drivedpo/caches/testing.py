"""A deterministic FAKE scorer for the cache's tests and benchmarks. It is not a PDM scorer.

``fake_score_candidates(metric_scene, candidates, interval_s)`` has the signature and result shape of
``navsim_drivedpo.scoring.score_candidates`` (each field (N,) float64 in its NAVSIM value set, score = PDMS), but
its values are a pure function of the scene token, the anchor index and the anchor poses (a hash), so the
cache machinery (packing, sharding, resume, determinism, verify, stats, loader, interop) can be tested without
the real scorer. It lives in the package (not under tests/) so spawned / forkserver / Ray workers and the
``--scorer`` CLI option can import it.

Environment knobs (read per call, so they reach worker processes):
  DRIVEDPO_FAKE_SCORER_DELAY_S  sleep this long per call (simulates a slow scorer, e.g. for kill tests)
  DRIVEDPO_FAKE_SCORER_FAIL     comma-separated tokens for which the call raises RuntimeError
"""

from __future__ import annotations

import hashlib
import os
import time

import numpy as np

from ..scoring.metric_sets import V1_1
from ..scoring.pdm_scorer import PDMScores

SCORER_VERSION = "fake-hash-v1"


FakeScores = PDMScores  # the fake scorer returns the real result type


def fake_scores(token: str, candidates: np.ndarray) -> FakeScores:
    """The fake sub-scores of ``candidates`` (N, T, 3) for ``token`` (deterministic)."""
    cand = np.ascontiguousarray(np.asarray(candidates, dtype="<f8"))
    n = cand.shape[0]
    h = hashlib.sha256(token.encode("utf-8") + b"|" + hashlib.sha256(cand.tobytes()).digest()).digest()
    rng = np.random.default_rng(np.frombuffer(h, dtype="<u8"))
    u = rng.random((7, n))
    nc = np.where(u[0] < 0.08, 0.0, np.where(u[0] < 0.12, 0.5, 1.0))
    dac = (u[1] >= 0.15).astype(np.float64)
    ddc = np.where(u[2] < 0.05, 0.0, np.where(u[2] < 0.15, 0.5, 1.0))
    ttc = (u[3] >= 0.2).astype(np.float64)
    c = (u[4] >= 0.1).astype(np.float64)
    ep = np.where(u[5] < 0.05, 0.0, np.where(u[5] > 0.97, 1.0, u[6]))
    ep = np.where(nc * dac == 0, 0.0, ep)
    score = V1_1.score({"nc": nc, "dac": dac, "ep": ep, "ttc": ttc, "c": c})
    progress_raw = ep * 40.0
    return FakeScores(nc, dac, ddc, ep, ttc, c, score, progress_raw)


def fake_score_candidates(metric_scene, candidates: np.ndarray, interval_s: float) -> FakeScores:
    """Scorer-contract-compatible fake: see the module docstring."""
    if interval_s not in (0.1, 0.5):
        raise ValueError(f"interval_s must be 0.1 or 0.5, got {interval_s}")
    delay = float(os.environ.get("DRIVEDPO_FAKE_SCORER_DELAY_S", "0") or 0)
    if delay > 0:
        time.sleep(delay)
    fail = [t for t in os.environ.get("DRIVEDPO_FAKE_SCORER_FAIL", "").split(",") if t]
    if metric_scene.token in fail:
        raise RuntimeError(f"fake scorer: forced failure for token {metric_scene.token}")
    return fake_scores(metric_scene.token, candidates)


def fake_score_bad_values(metric_scene, candidates: np.ndarray, interval_s: float) -> FakeScores:
    """A broken fake scorer whose NC is 0.3 for the first anchor (must be rejected by the packer)."""
    r = fake_scores(metric_scene.token, candidates)
    r.nc = r.nc.copy()
    r.nc[0] = 0.3
    return r


fake_score_candidates.SCORER_VERSION = SCORER_VERSION
fake_score_bad_values.SCORER_VERSION = SCORER_VERSION + "-bad"
