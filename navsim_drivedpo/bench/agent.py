"""Agent timing figures for ``make bench``: :func:`bench_agent`.

Measures, on the CPU it runs on (torch's default thread count):

Times are medians over ``reps`` calls after a warm-up call.

* light config (the shipped 256 x 40 vocabulary): forward + ``compute_loss`` + backward for a batch of
  16 (features built from synthetic scenes, tiled), for ``loss="distill"`` and ``loss="dpo"``
  (DPO adds the reference forward and the pair sampling);
* ``compute_trajectory`` per scene (feature building from the AgentInput + forward + selection);
* trainable parameter counts of the light and the paper-default configs, for 40-pose (0.1 s) and
  8-pose (0.5 s) anchors (only the anchor tokenizer's input layer depends on the pose count; nothing
  depends on the number of anchors).
"""

from __future__ import annotations

import tempfile
import time
from typing import Dict, Optional

import numpy as np
import torch

from ..scoring.metric_sets import SCORE_KEY, V1_1

__all__ = ["bench_agent"]


class _RandomScores:
    def __init__(self, n: int):
        self.n = n

    def get(self, token):
        r = np.random.default_rng(abs(hash(token)) % (2**32))
        nc, dac, ep, ttc = (
            r.choice([0, 0.5, 1], self.n),
            r.choice([0, 1], self.n),
            r.random(self.n),
            r.choice([0, 1], self.n),
        )
        row = {"nc": nc, "dac": dac, "ddc": np.ones(self.n), "ep": ep, "ttc": ttc, "c": np.ones(self.n)}
        row[SCORE_KEY] = V1_1.score(row)
        return row


def _timeit(fn, reps: int) -> float:
    """Median wall time of ``reps`` calls after one warm-up call (the median resists a busy shared CPU)."""
    fn()
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_agent(
    batch: int = 16,
    reps: int = 5,
    scenes: int = 4,
    vocabulary_path: Optional[str] = None,
    verbose: bool = True,
    threads: Optional[int] = None,
) -> Dict[str, float]:
    """Print and return the figures listed in the module docstring (seconds, parameter counts).

    ``threads`` sets ``torch.set_num_threads`` for the run (restored afterwards); on a CPU shared with
    other busy processes 1 thread gives steadier (and often faster) figures than the default.
    """
    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        return _bench(batch, reps, scenes, vocabulary_path, verbose)
    finally:
        torch.set_num_threads(previous)


def _bench(batch: int, reps: int, scenes: int, vocabulary_path: Optional[str], verbose: bool) -> Dict[str, float]:
    from ..anchors.vocabulary import load_vocabulary, resolve_vocabulary_path
    from ..model import DriveDPOModelConfig, DriveDPOPolicy, make_synthetic_vocabulary
    from ..scenes.io import list_scene_files, load_scene
    from ..synthetic.generator import generate_suite
    from ..agent.drivedpo_agent import DriveDPOAgent
    from ..agent.inference import scene_features

    torch.manual_seed(0)
    vocab = load_vocabulary(resolve_vocabulary_path(vocabulary_path))
    out: Dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="drivedpo-bench-") as d:
        generate_suite(d, scenes, seed=0, progress=False)
        records = [load_scene(p) for p in list_scene_files(d)]
    source = _RandomScores(len(vocab))
    for loss in ("distill", "dpo"):
        agent = DriveDPOAgent(config={"preset": "light"}, vocabulary=vocab, loss=loss, score_source=source)
        fbs, tbs = agent.get_feature_builders(), agent.get_target_builders()
        items = []
        for r in records:
            t = {}
            for b in tbs:
                t.update(b.compute_targets(r.scene))
            items.append((scene_features(agent, r.scene.get_agent_input()), t))
        idx = [i % len(items) for i in range(batch)]
        feats = {k: torch.stack([items[i][0][k] for i in idx]) for k in items[0][0]}
        targs = {k: torch.stack([items[i][1][k] for i in idx]) for k in items[0][1]}
        opt = agent.get_optimizers()
        agent.train()

        def step():
            opt.zero_grad(set_to_none=True)
            pred = agent.forward(feats)
            agent.compute_loss(feats, targs, pred).backward()

        out[f"light_{loss}_fwd_bwd_b{batch}_s"] = _timeit(step, reps)
        if loss == "distill":
            agent.eval()
            inputs = [r.scene.get_agent_input() for r in records]
            per = _timeit(lambda: [agent.compute_trajectory(ai) for ai in inputs], max(1, reps // 2)) / len(inputs)
            out["light_compute_trajectory_s"] = per
            fb_time = _timeit(lambda: [b.compute_features(ai) for ai in inputs for b in fbs], max(1, reps // 2)) / len(
                inputs
            )
            out["light_feature_building_s"] = fb_time

    for name, cfg in (("light", DriveDPOModelConfig.light()), ("default", DriveDPOModelConfig())):
        for t, dt in ((40, 0.1), (8, 0.5)):
            policy = DriveDPOPolicy(
                cfg.replace(num_anchors=16, num_poses=t, pose_interval=dt), make_synthetic_vocabulary(16, t, dt)
            )
            out[f"params_{name}_T{t}"] = float(sum(p.numel() for p in policy.parameters() if p.requires_grad))
            del policy

    if verbose:
        print(
            f"agent bench ({torch.get_num_threads()} torch threads; light config, {len(vocab)} x {vocab.shape[1]} "
            "anchors)"
        )
        print(
            f"  light forward+loss+backward, batch {batch}: distill "
            f"{out[f'light_distill_fwd_bwd_b{batch}_s'] * 1e3:8.1f} ms"
            f"   dpo {out[f'light_dpo_fwd_bwd_b{batch}_s'] * 1e3:8.1f} ms"
        )
        print(
            f"  light compute_trajectory per scene:      {out['light_compute_trajectory_s'] * 1e3:8.1f} ms"
            f"   (feature building {out['light_feature_building_s'] * 1e3:.1f} ms)"
        )
        for name in ("light", "default"):
            print(
                f"  parameters {name:8s}: {out[f'params_{name}_T40'] / 1e6:7.3f} M (40-pose anchors)   "
                f"{out[f'params_{name}_T8'] / 1e6:7.3f} M (8-pose anchors)"
            )
    return out


if __name__ == "__main__":  # pragma: no cover
    bench_agent()
