import shutil

import numpy as np
import pytest

from cachehelpers import FAKE, make_anchors


@pytest.fixture(scope="session")
def cache_env(tmp_path_factory, synthetic_suite):
    """Shared inputs: 10 synthetic scenes, a (48, 40, 3) and a (48, 8, 3) vocabulary, a reference cache."""
    from navsim_drivedpo.caches import build_cache

    root = tmp_path_factory.mktemp("cache_env")
    scenes = synthetic_suite(10, seed=3)
    a40 = str(root / "anchors40.npy")
    np.save(a40, make_anchors(48, 40))
    a8 = str(root / "anchors8.npy")
    np.save(a8, make_anchors(48, 8, seed=1))
    ref = str(root / "ref")
    r = build_cache(ref, a40, scenes_dir=scenes, score_fn=FAKE, shard_size=3, progress=False)
    assert r.ok and r.num_shards == 4
    return {"root": root, "scenes": scenes, "a40": a40, "a8": a8, "ref": ref, "shard_size": 3}


@pytest.fixture
def copy_ref(cache_env, tmp_path):
    def _copy(name="c"):
        d = str(tmp_path / name)
        shutil.copytree(cache_env["ref"], d)
        return d

    return _copy
