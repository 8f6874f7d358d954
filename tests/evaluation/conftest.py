import json
import os
import shutil

import pytest

SPLITS = ("train", "train", "val", "val", "val", "train")


@pytest.fixture(scope="session")
def eval_suite(tmp_path_factory, synthetic_suite):
    """Six synthetic scenes (one per family). The manifest's split fields are set here (3 'val' scenes),
    independently of the generator's split rule; select_scenes reads splits from the manifest."""
    d = str(tmp_path_factory.mktemp("eval_suite") / "suite")
    shutil.copytree(synthetic_suite(6, seed=0), d)  # the manifest is rewritten below
    with open(os.path.join(d, "manifest.json")) as fh:
        entries = json.load(fh)["scenes"]
    mpath = os.path.join(d, "manifest.json")
    with open(mpath) as fh:
        manifest = json.load(fh)
    for e, s in zip(manifest["scenes"], SPLITS):
        e["split"] = s
    with open(mpath, "w") as fh:
        json.dump(manifest, fh)
    for e, s in zip(entries, SPLITS):
        e["split"] = s
    return d, entries
