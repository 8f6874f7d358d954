"""NAVSIM's log names and the split configs of an exported dataset (``drivedpo scenes export-navsim``).

The exported logs take their names from NAVSIM's own ``train_logs`` / ``val_logs`` / ``test_logs`` lists
(``config/training/default_train_val_test_log_split.yaml``), so that ``run_training.py``'s log split applies
unchanged. The split configs ``e2e_tiny_trainval`` / ``e2e_tiny_test`` (``config/common/train_test_split/``) are
added to a NAVSIM checkout that is a copy (never a git repository):

* v1.1: both splits read every 14-frame scene (4 history + 10 future) of every log.
* v2 (NAVSIM v2.2's ``SceneFilter`` fields): no synthetic scenes (a one-stage split, as navtest); the stage-two
  token lists are empty lists, not null (``run_create_submission_pickle.py`` iterates
  ``SceneLoader.reactive_tokens_stage_two``, None for null). ``e2e_tiny_test`` reads two adjacent 13-frame scenes
  (4 history + 9 future, 4.5 s: more than the 4 s that metric caching and scoring read) per 14-frame log:
  ``run_pdm_score_one_stage.py`` needs at least one pair of scenes 0.5 s apart in one log (with none,
  ``create_scene_aggregators`` fails in ``pd.concat([])``), and the second one is scored with the two-frame
  extended comfort (EC) against the first.
"""

from __future__ import annotations

import os
from typing import List

from ..common.atomic import atomic_write_text

NAVSIM_VERSIONS = ("v1.1", "v2")
LOG_SPLIT = "navsim/planning/script/config/training/default_train_val_test_log_split.yaml"
SPLIT_DIR = "navsim/planning/script/config/common/train_test_split"
LOG_KINDS = ("train_logs", "val_logs", "test_logs")

SPLIT_YAML = """# tiny synthetic split written by drivedpo scenes export-navsim; every scene of every log
defaults:
  - scene_filter: {scene_filter}

data_split: {data_split}
"""
FILTER_YAML = """# drivedpo scenes export-navsim: all 14-frame scenes (4 history + 10 future) of every log
_target_: navsim.common.dataclasses.SceneFilter
_convert_: 'all'

num_history_frames: 4
num_future_frames: 10
frame_interval: 1
has_route: true

max_scenes: null
log_names: null
tokens: null
"""
FILTER_YAML_V2 = (
    FILTER_YAML.replace("export-navsim:", "export-navsim --version v2:")
    + """include_synthetic_scenes: false
synthetic_scene_tokens: null
reactive_synthetic_initial_tokens: []
non_reactive_synthetic_initial_tokens: []
"""
)
FILTER_YAML_V2_ADJACENT = FILTER_YAML_V2.replace(
    "all 14-frame scenes (4 history + 10 future)", "every 13-frame scene (4 history + 9 future, 2 per log)"
).replace("num_future_frames: 10", "num_future_frames: 9")


def navsim_log_names(navsim_root: str, key: str, n: int) -> List[str]:
    """The first ``n`` log names of NAVSIM's ``key`` list (one of :data:`LOG_KINDS`) under ``navsim_root``."""
    if key not in LOG_KINDS:
        raise ValueError(f"log kind: unknown {key!r} (known: {', '.join(LOG_KINDS)})")
    path = os.path.join(navsim_root, LOG_SPLIT)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no NAVSIM log-split list (--navsim-root: a NAVSIM checkout copy)")
    out, inside = [], False
    with open(path) as fh:
        for line in fh:
            if not line.startswith(" "):
                inside = line.strip() == f"{key}:"
                continue
            if inside and line.strip().startswith("- "):
                out.append(line.strip()[2:].strip().strip("'\""))
                if len(out) == n:
                    break
    if len(out) < n:
        raise ValueError(f"{path}: {key}: {len(out)} log names, fewer than the {n} the dataset needs")
    return out


def write_split_configs(navsim_root: str, navsim_version: str = "v1.1") -> List[str]:
    """Add the split configs of ``navsim_version`` to the NAVSIM copy ``navsim_root``; returns their paths."""
    if navsim_version not in NAVSIM_VERSIONS:
        raise ValueError(f"--version: unknown NAVSIM version {navsim_version!r} (known: {', '.join(NAVSIM_VERSIONS)})")
    d = os.path.join(navsim_root, SPLIT_DIR)
    if os.path.isdir(os.path.join(navsim_root, ".git")):
        raise ValueError(f"{navsim_root}: a git checkout; give a copy (e.g. a `git archive` extract)")
    if not os.path.isdir(os.path.join(d, "scene_filter")):
        raise FileNotFoundError(f"{os.path.join(d, 'scene_filter')}: no such folder (--navsim-root: a NAVSIM copy)")
    trainval = SPLIT_YAML.format(data_split="e2e_tiny_trainval", scene_filter="e2e_tiny")
    if navsim_version == "v1.1":
        files = {
            os.path.join(d, "e2e_tiny_trainval.yaml"): trainval,
            os.path.join(d, "e2e_tiny_test.yaml"): SPLIT_YAML.format(
                data_split="e2e_tiny_test", scene_filter="e2e_tiny"
            ),
            os.path.join(d, "scene_filter", "e2e_tiny.yaml"): FILTER_YAML,
        }
    else:  # the test split: two adjacent scenes per log (frames 0-12 and 1-13, 4 history + 9 future)
        test = SPLIT_YAML.format(data_split="e2e_tiny_test", scene_filter="e2e_tiny_adjacent")
        files = {
            os.path.join(d, "e2e_tiny_trainval.yaml"): trainval,
            os.path.join(d, "e2e_tiny_test.yaml"): test,
            os.path.join(d, "scene_filter", "e2e_tiny.yaml"): FILTER_YAML_V2,
            os.path.join(d, "scene_filter", "e2e_tiny_adjacent.yaml"): FILTER_YAML_V2_ADJACENT,
        }
    for p, text in files.items():
        atomic_write_text(p, text)
    return list(files)
