"""Importing this module loads the scorer and its compiled kernels (a warm-up scoring of a small synthetic
scene), once, in the importing process.

It lives in ``caches`` (layer 7) because the warm-up scene comes from ``synthetic`` (layer 6), which ``scoring``
(layer 4) may not import. ``cache build --workers N`` names it in the forkserver's preload list
(:func:`.runners.run_pool`): the server imports it once, and every worker is forked from the server with numpy,
shapely, numba and the kernels already in memory, instead of each worker importing them and loading ~20 kernels
from numba's disk cache on its first scene (~0.7 s of CPU per worker, measured). Without numba the warm-up runs
the numpy path (imports only). Nothing else imports it.
"""

from __future__ import annotations

import numpy as np

from ..simulation.backend import resolve_backend


def warm_up() -> float:
    """Score 128 straight-ahead candidates on a tiny synthetic scene (every kernel of the 8192-anchor path: the
    raster path needs >= 20,000 box points); returns the seconds it took."""
    import time

    from ..synthetic import generator
    from ..scoring.pdm_scorer import score_candidates

    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    world = None
    while world is None:  # a family draw may be rejected (None)
        world = generator.FAMILIES["lead_braking"](rng)
    scene = generator.world_to_record(world, "preload", "preload", rng, with_sensors=False).metric  # no rendering
    t = np.arange(1, 41) * 0.1
    speeds = np.linspace(0.0, 15.0, 128)[:, None]
    cands = np.stack([speeds * t, np.zeros((128, 40)), np.zeros((128, 40))], axis=-1)
    score_candidates(scene, cands, 0.1, backend=resolve_backend())
    return time.perf_counter() - t0


try:
    SECONDS = warm_up()
except Exception:  # a preload must never break the pool: the workers then load the kernels themselves
    SECONDS = None
