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
