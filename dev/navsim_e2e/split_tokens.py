"""Write the token list of a NAVSIM v1.1 split, one token per line: the tokens that NAVSIM's
``run_create_submission_pickle.py`` (and ``run_pdm_score.py``) iterate, i.e. NAVSIM's own ``SceneLoader`` over
``$OPENSCENE_DATA_ROOT/navsim_logs/<data_split>`` with the split's scene filter. ``drivedpo submit --check
SUBMISSION --split-tokens FILE`` then checks that a submission covers exactly these tokens.

Run it where NAVSIM v1.1 is importable (installed, or its checkout and nuplan-devkit's on ``PYTHONPATH``)::

    python dev/navsim_e2e/split_tokens.py private_test_e2e --out private_test_e2e_tokens.txt

``split``: the name of a config in NAVSIM's ``config/common/train_test_split/`` (``navtest``, ``private_test_e2e``,
``warmup_test_e2e``, or one added to the checkout such as ``drivedpo scenes export-navsim``'s ``e2e_tiny_test``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def split_tokens(navsim_root: str, data_root: str, split: str) -> list:
    """The tokens of ``split`` in NAVSIM's order (``SceneLoader.tokens``)."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate
    from navsim.common.dataloader import SceneLoader

    config_dir = Path(navsim_root).resolve() / "navsim" / "planning" / "script" / "config" / "common"
    config_dir = config_dir / "train_test_split"
    if not (config_dir / f"{split}.yaml").is_file():
        raise FileNotFoundError(f"{config_dir / (split + '.yaml')}: no such split config (train_test_split={split})")
    with initialize_config_dir(config_dir=str(config_dir), version_base=None):
        cfg = compose(config_name=split)
    logs = Path(data_root) / "navsim_logs" / cfg.data_split
    if not logs.is_dir():
        raise FileNotFoundError(f"{logs}: no such folder (the logs of data_split={cfg.data_split})")
    loader = SceneLoader(
        data_path=logs,
        sensor_blobs_path=Path(data_root) / "sensor_blobs" / cfg.data_split,
        scene_filter=instantiate(cfg.scene_filter),
    )
    return list(loader.tokens)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("split", help="NAVSIM's train_test_split config name (navtest, private_test_e2e, ...)")
    ap.add_argument("--out", required=True, help="token file to write (one token per line)")
    ap.add_argument("--navsim-root", default=os.environ.get("NAVSIM_DEVKIT_ROOT"), help="default: $NAVSIM_DEVKIT_ROOT")
    ap.add_argument("--data-root", default=os.environ.get("OPENSCENE_DATA_ROOT"), help="default: $OPENSCENE_DATA_ROOT")
    a = ap.parse_args(argv)
    for name, value in (
        ("--navsim-root / NAVSIM_DEVKIT_ROOT", a.navsim_root),
        ("--data-root / OPENSCENE_DATA_ROOT", a.data_root),
    ):
        if not value:
            print(f"split_tokens: {name} is not set", file=sys.stderr)
            return 2
    try:
        tokens = split_tokens(a.navsim_root, a.data_root, a.split)
    except FileNotFoundError as e:
        print(f"split_tokens: {e}", file=sys.stderr)
        return 2
    tmp = a.out + ".tmp"
    with open(tmp, "w") as fh:
        fh.write("".join(t + "\n" for t in tokens))
    os.replace(tmp, a.out)
    print(f"split_tokens: {len(tokens)} tokens of {a.split} -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
