"""The scoring processes' warm-up is an explicit call (the pool initializer's; the forkserver's preload entry),
not a side effect of importing the warm-up module."""

import importlib

from fault_injection import FAKE


def test_importing_preload_does_not_warm_up():
    from navsim_drivedpo.caches import preload

    importlib.reload(preload)  # the module's import, again
    assert preload._done is False and preload._seconds is None


def test_pool_initializer_warms_our_scorer_once(monkeypatch):
    import navsim_drivedpo.common.processes as processes
    from navsim_drivedpo.caches import preload, workers

    calls = []
    monkeypatch.setattr(preload, "_done", False)
    monkeypatch.setattr(preload, "_seconds", None)
    monkeypatch.setattr(preload, "warm_up", lambda: calls.append(1) or 0.25)
    monkeypatch.setattr(processes, "die_with_parent", lambda owner_pid=None: None)  # this is no pool worker
    monkeypatch.setattr(workers, "WorkerContext", lambda *args: object())
    monkeypatch.setattr(workers, "_WORKER_CTX", None)
    workers.init_worker(("scenes",), FAKE, None, 0.1)
    assert calls == []  # another scorer: nothing to warm up
    workers.init_worker(("scenes",), None, None, 0.1)
    workers.init_worker(("scenes",), "navsim_drivedpo.scoring.v2:score_candidates_v2", None, 0.1)
    assert calls == [1]  # our scorer: once per process (a worker forked from the warmed forkserver: never)
    assert preload.warm_up_once() == 0.25


def test_failed_warm_up_is_not_fatal(monkeypatch):
    from navsim_drivedpo.caches import preload

    def broken():
        raise RuntimeError("no kernels")

    monkeypatch.setattr(preload, "_done", False)
    monkeypatch.setattr(preload, "_seconds", None)
    monkeypatch.setattr(preload, "warm_up", broken)
    assert preload.warm_up_once() is None  # the first scene then loads the kernels


def test_compile_all_scores_with_every_scorer(monkeypatch):
    """``python -m navsim_drivedpo.caches.preload`` (run by ``make venv``) scores the warm-up scene with the v1.1,
    v2 and reactive v2 scorers, so every kernel they use is compiled into numba's cache at install."""
    from navsim_drivedpo.caches import preload
    from navsim_drivedpo.scoring import scene_scorer

    seen = []
    real = scene_scorer.SceneScorer.score

    def score(self, candidates, interval_s=0.1, **kw):
        out = real(self, candidates, interval_s, **kw)
        seen.append((self.metric_set, type(self.scorer).__name__, len(out.score)))
        return out

    monkeypatch.setattr(scene_scorer.SceneScorer, "score", score)
    assert preload.compile_all() > 0
    assert [s[0] for s in seen] == ["v1.1", "v2", "v2"] and all(n == 128 for *_, n in seen)
    assert len({s[1] for s in seen}) == 3  # three distinct scorers (log replay v1.1, v2, reactive v2)
