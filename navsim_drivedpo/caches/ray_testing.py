"""Fault injection for the Ray cache-build test (tests/caches/test_cache_ray.py): a fake scorer that kills the
Ray worker process it runs in, once, when it meets a chosen scene.

``killing_fake_score_candidates`` is :func:`.testing.fake_score_candidates` (same values, same
``SCORER_VERSION``, so the cache it builds must equal the fake scorer's byte for byte) except that, when
``$DRIVEDPO_RAY_KILL_TOKEN`` names the scene being scored and the marker file ``$DRIVEDPO_RAY_KILL_MARKER``
does not exist yet, it creates the marker (holding its pid) and sends itself SIGKILL: the worker dies
mid-task, as on a node failure, and Ray must retry the task elsewhere. Not for production use.
"""

from __future__ import annotations

import os
import signal

from .testing import SCORER_VERSION, fake_score_candidates

KILL_TOKEN_ENV = "DRIVEDPO_RAY_KILL_TOKEN"
KILL_MARKER_ENV = "DRIVEDPO_RAY_KILL_MARKER"


def killing_fake_score_candidates(metric_scene, candidates, interval_s):
    """The fake scorer, killing its own process the first time it scores the scene $DRIVEDPO_RAY_KILL_TOKEN."""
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


killing_fake_score_candidates.SCORER_VERSION = SCORER_VERSION
