"""Processes (issue 15): `--workers N` cache-build workers die with their parent, the temporary file of an
interrupted checkpoint save is removed on the next start, output files get the modes the umask asks for."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import textwrap
import time

import pytest

from navsim_drivedpo.common.atomic import TMP_PREFIX

from relhelpers import FAKE, suite_and_anchors


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    return suite_and_anchors(tmp_path_factory.mktemp("proc"), 4)


def _children() -> dict:
    """ppid -> [pid] of every process (from /proc)."""
    out: dict = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        out.setdefault(ppid, []).append(int(name))
    return out


def _descendants(pid: int) -> list:
    tree, todo, found = _children(), [pid], []
    while todo:
        for c in tree.get(todo.pop(), []):
            found.append(c)
            todo.append(c)
    return found


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("start_method", ["forkserver", "spawn"])
@pytest.mark.slow
def test_workers_die_when_only_their_parent_is_killed(env, tmp_path, start_method):
    code = textwrap.dedent(f"""
        from navsim_drivedpo.caches import build_cache
        build_cache({str(tmp_path / "cache")!r}, {env["anchors"]!r}, scenes_dir={env["scenes"]!r}, workers=2,
                    score_fn={FAKE!r}, start_method={start_method!r}, progress=False)
    """)
    envv = dict(os.environ, DRIVEDPO_FAKE_SCORER_DELAY_S="30", OMP_NUM_THREADS="1")
    p = subprocess.Popen([sys.executable, "-c", code], env=envv, start_new_session=True)
    workers: list = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # until both workers are up (and busy in the slow fake scorer)
            workers = [c for c in _descendants(p.pid) if _alive(c)]
            # the resource tracker, (the fork server,) the 2 workers
            if len(workers) >= 3 + (start_method == "forkserver"):
                break
            assert p.poll() is None, "the build ended early"
            time.sleep(0.2)
        assert len(workers) >= 2, workers
        time.sleep(3.0)  # the pool initializers have run (the workers sit in the 30 s fake scorer)
        os.kill(p.pid, signal.SIGKILL)  # the parent only: its workers get no signal
        p.wait(timeout=30)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.1)
        left = [w for w in workers if _alive(w)]
        assert not left, f"workers still running after their parent was killed: {left}"
    finally:
        for w in workers:  # only the processes this test started
            if _alive(w):
                os.kill(w, signal.SIGKILL)
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
            p.wait()


@pytest.mark.slow
def test_an_interrupted_checkpoint_save_is_cleaned_on_the_next_start(env, tmp_path):
    """A child killed (SIGKILL) in the middle of an atomic checkpoint save leaves its temporary file; the next
    training start in that run directory removes it and writes complete checkpoints."""
    from navsim_drivedpo.agent.config_loading import shipped_agent_yaml
    from navsim_drivedpo.caches import build_cache
    from navsim_drivedpo.training.trainer import StageConfig, TrainConfig, train

    stage = tmp_path / "run" / "distill"
    stage.mkdir(parents=True)
    code = textwrap.dedent(f"""
        import os, signal
        from navsim_drivedpo.common.atomic import atomic_write_with
        def writer(fh):
            fh.write(b"x" * (1 << 20))
            fh.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        atomic_write_with({str(stage / "state_last.pt")!r}, writer)
    """)
    r = subprocess.run([sys.executable, "-c", code], timeout=120)
    assert r.returncode == -signal.SIGKILL
    left = [n for n in os.listdir(stage) if n.startswith(TMP_PREFIX)]
    assert len(left) == 1 and not (stage / "state_last.pt").exists()
    cache = str(tmp_path / "cache")
    build_cache(cache, env["anchors"], scenes_dir=env["scenes"], score_fn=FAKE, progress=False)
    cfg = TrainConfig(
        scenes=env["scenes"],
        pdms_cache=cache,
        out=str(tmp_path / "run"),
        agent=shipped_agent_yaml("drivedpo_agent_light"),
        agent_overrides={"vocabulary_path": env["anchors"]},
        train_split=None,
        batch_size=2,
        distill=StageConfig(epochs=1),
        dpo=StageConfig(epochs=1),
        progress=False,
    )
    train(cfg, ["distill"])
    assert not [n for n in os.listdir(stage) if n.startswith(TMP_PREFIX)]
    import torch

    state = torch.load(stage / "state_last.pt", weights_only=True)  # complete and loadable
    assert state["stage"] == "distill" and state["epoch"] == 0 and "agent" in state


@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o027, 0o640), (0o077, 0o600), (0o002, 0o664)])
@pytest.mark.slow
def test_output_files_get_the_umask_mode(env, tmp_path, umask, mode):
    """Atomic writes (mkstemp makes 0600) end with the mode a plain open() would give: 0666 & ~umask; checked on
    the writers' own outputs: text / bytes / npz, a scene file, a cache's header, index and shards."""
    out = tmp_path / "o"
    code = textwrap.dedent(f"""
        import os, shutil
        os.umask({umask})
        import numpy as np
        from navsim_drivedpo.common.atomic import atomic_write_text, atomic_write_bytes, atomic_save_npz
        from navsim_drivedpo.caches import build_cache
        from navsim_drivedpo.scenes.io import list_scene_files, load_scene, save_scene
        o = {str(out)!r}
        os.makedirs(o)
        atomic_write_text(os.path.join(o, "a.txt"), "x")
        atomic_write_bytes(os.path.join(o, "b.bin"), b"x")
        atomic_save_npz(os.path.join(o, "c.npz"), a=np.zeros(3))
        scenes = os.path.join(o, "scenes")
        f = list_scene_files({env["scenes"]!r})[0]
        save_scene(os.path.join(scenes, os.path.basename(f)), load_scene(f))
        build_cache(os.path.join(o, "cache"), {env["anchors"]!r}, scenes_dir=scenes, score_fn={FAKE!r},
                    progress=False)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    files = [os.path.join(root, n) for root, _, names in os.walk(out) for n in names]
    assert len(files) == 8  # a.txt b.bin c.npz, the scene, header index shard .lock
    modes = {os.path.relpath(f, out): oct(stat.S_IMODE(os.stat(f).st_mode)) for f in files}
    assert set(modes.values()) == {oct(mode)}, modes
