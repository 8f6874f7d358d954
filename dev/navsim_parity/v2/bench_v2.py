#!/usr/bin/env python3
"""Time v2 (EPDMS) against v1.1 (PDMS) scoring of the same candidates on the same scenes, in one process,
alternating the two so both see the same machine load; reports the minimum and the median of the repeats.

    .venv/bin/python dev/navsim_parity/v2/bench_v2.py --vocab ../shared/data/navtrain_vocab_8192.npy \\
        --scenes tests/fixtures/navsim_v2/scenes/straight_3lane_lead.json --repeats 5
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
sys.path.insert(0, ROOT)


def main() -> None:
    from navsim_drivedpo.scenes.scene_json import load_scene_json
    from navsim_drivedpo.scoring import score_candidates
    from navsim_drivedpo.scoring.v2 import score_candidates_v2

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vocab", required=True)
    ap.add_argument("--scenes", nargs="+", required=True)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--backend", default=None)
    a = ap.parse_args()
    vocab = np.load(a.vocab)
    for path in a.scenes:
        scene = load_scene_json(path)
        score_candidates(scene, vocab[:64], 0.1, backend=a.backend)  # compile / warm caches
        score_candidates_v2(scene, vocab[:64], 0.1, backend=a.backend)
        t1, t2 = [], []
        for _ in range(a.repeats):
            t = time.perf_counter()
            score_candidates(scene, vocab, 0.1, backend=a.backend)
            t1.append(time.perf_counter() - t)
            t = time.perf_counter()
            score_candidates_v2(scene, vocab, 0.1, backend=a.backend)
            t2.append(time.perf_counter() - t)
        name = os.path.basename(path)[:-5]
        print(
            f"{name}: {len(vocab)} candidates, v1.1 min {min(t1):.3f} s / median {statistics.median(t1):.3f} s, "
            f"v2 min {min(t2):.3f} s / median {statistics.median(t2):.3f} s, "
            f"ratio of minima {min(t2) / min(t1):.2f}"
        )


if __name__ == "__main__":
    main()
