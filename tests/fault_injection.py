"""Fault injection for the cache tests: deterministic FAKE scorers (not PDM scorers) and a scorer that kills its
own Ray worker. Test code only: the package has no hook for it; the tests pass these functions to the builder as
an ordinary scorer (``score_fn=`` / ``--scorer MODULE:FUNCTION``), and worker processes import this module by
name: pytest puts ``tests/`` on ``sys.path`` (spawn and forkserver workers inherit it) and ``tests/conftest.py``
puts it on ``PYTHONPATH`` for subprocesses and Ray workers.

``fake_score_candidates(metric_scene, candidates, interval_s)`` has the signature and result type of
``navsim_drivedpo.scoring.score_candidates`` (each field (N,) float64 in its NAVSIM value set, score = PDMS), but
its values are a pure function of the scene token, the anchor index and the anchor poses (a hash), so the cache
machinery (packing, sharding, resume, determinism, verify, stats, loader, interop) is tested without the real
scorer.

Environment knobs (read per call, so they reach worker processes):
  DRIVEDPO_FAKE_SCORER_DELAY_S  sleep this long per call (simulates a slow scorer, e.g. for kill tests)
  DRIVEDPO_FAKE_SCORER_FAIL     comma-separated tokens for which the call raises RuntimeError
  DRIVEDPO_RAY_KILL_TOKEN, DRIVEDPO_RAY_KILL_MARKER   see :func:`killing_fake_score_candidates`
"""

from __future__ import annotations

import hashlib
import os
import signal
import time

import numpy as np

from navsim_drivedpo.scoring.metric_sets import V1_1
from navsim_drivedpo.scoring.pdm_scorer import PDMScores

SCORER_VERSION = "fake-hash-v1"
#: the fake scorers by name, as the builder's ``score_fn`` / the CLI's ``--scorer`` take them
FAKE = "fault_injection:fake_score_candidates"
FAKE_BAD = "fault_injection:fake_score_bad_values"
KILLER = "fault_injection:killing_fake_score_candidates"

KILL_TOKEN_ENV = "DRIVEDPO_RAY_KILL_TOKEN"
KILL_MARKER_ENV = "DRIVEDPO_RAY_KILL_MARKER"


def fake_scores(token: str, candidates: np.ndarray) -> PDMScores:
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
    return PDMScores(nc, dac, ddc, ep, ttc, c, score, progress_raw)


def fake_score_candidates(metric_scene, candidates: np.ndarray, interval_s: float) -> PDMScores:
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


def fake_score_bad_values(metric_scene, candidates: np.ndarray, interval_s: float) -> PDMScores:
    """A broken fake scorer whose NC is 0.3 for the first anchor (must be rejected by the packer)."""
    r = fake_scores(metric_scene.token, candidates)
    r.nc = r.nc.copy()
    r.nc[0] = 0.3
    return r


def killing_fake_score_candidates(metric_scene, candidates, interval_s):
    """:func:`fake_score_candidates` (same values, same ``SCORER_VERSION``: the cache it builds must equal the fake
    scorer's byte for byte), except that when ``$DRIVEDPO_RAY_KILL_TOKEN`` names the scene being scored and the
    marker file ``$DRIVEDPO_RAY_KILL_MARKER`` does not exist yet, it creates the marker (holding its pid) and sends
    itself SIGKILL: the worker dies mid-task, as on a node failure, and Ray must retry the task elsewhere."""
    token, marker = os.environ.get(KILL_TOKEN_ENV), os.environ.get(KILL_MARKER_ENV)
    if token and marker and getattr(metric_scene, "token", None) == token:
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:  # killed once already: this is the retry
            pass
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            os.kill(os.getpid(), signal.SIGKILL)
    return fake_score_candidates(metric_scene, candidates, interval_s)


fake_score_candidates.SCORER_VERSION = SCORER_VERSION
fake_score_bad_values.SCORER_VERSION = SCORER_VERSION + "-bad"
killing_fake_score_candidates.SCORER_VERSION = SCORER_VERSION
