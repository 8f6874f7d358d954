#!/usr/bin/env python3
"""PDMS / EPDMS rewards inside NAVSIM's ``AbstractAgent.compute_loss``: a policy-gradient agent over the anchors.

NAVSIM's training loop (``run_training.py``, its ``AgentLightningModule``) builds every sample with the agent's
feature and target builders (``compute_features(agent_input)``, ``compute_targets(scene)``), collates them, and per
batch calls ``predictions = agent.forward(features)`` then ``loss = agent.compute_loss(features, targets,
predictions)``. This example plugs the scorer into that path:

- :class:`SceneTokenTargetBuilder` stores each sample's scene token (``scene.scene_metadata.initial_token``) as a
  fixed-length uint8 tensor, so the token survives NAVSIM's collation and reaches ``compute_loss``;
- :class:`RewardScorers` maps a token to a :class:`~navsim_drivedpo.scoring.scene_scorer.SceneScorer`, built once
  per scene on first use from ``load(token) -> MetricScene``: our scene folder (:func:`scene_folder_source`) or a
  NAVSIM metric cache (``integrations.navsim_adapter.MetricCacheDir(cache_dir).load``, which converts NAVSIM's
  ``MetricCache``);
- :class:`OnlineRewardAgent` (a ``DriveDPOAgent``: the same policy, features and checkpoints) samples ``samples``
  anchors per scene from the policy's distribution, scores them (PDMS for ``metric_set="v1.1"``, EPDMS for
  ``"v2"``), and returns the REINFORCE loss ``-mean((r - mean_scene(r)) * log pi(a))``: its gradient flows to the
  policy through ``log_probs``; the rewards themselves are constants.

Run it (synthetic scenes are generated when no folder is given; ``--measure`` prints the step time with and
without the scoring)::

    python examples/online_reward_agent.py [--scenes DIR] [--vocabulary FILE] [--metric-set v1.1|v2]
        [--batch 8] [--samples 64] [--steps 10] [--measure]

Frames and units: anchors are rear-axle poses (x [m], y [m], heading [rad]) in the current ego frame, pose k at
(k + 1) x the vocabulary's interval; rewards are per-candidate scores in [0, 1].
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np
import torch
from torch import Tensor

from navsim_drivedpo.agent import DriveDPOAgent
from navsim_drivedpo.scoring.scene_scorer import SceneScorer

try:  # inside a NAVSIM checkout the builder is one of NAVSIM's; standalone any object with the two methods
    from navsim.planning.training.abstract_feature_target_builder import AbstractTargetBuilder
except ImportError:  # pragma: no cover - depends on the environment
    AbstractTargetBuilder = object

#: the target key that carries the scene token, and its fixed length in bytes (NAVSIM tokens are 16 hex digits)
TOKEN_KEY = "scene_token"
TOKEN_BYTES = 64


def encode_token(token: str) -> Tensor:
    """``token`` as a (TOKEN_BYTES,) uint8 tensor (UTF-8, zero-padded): a target NAVSIM's collation can stack."""
    raw = str(token).encode("utf-8")
    if not raw or len(raw) > TOKEN_BYTES or b"\0" in raw:
        raise ValueError(f"scene token {token!r}: expected 1 to {TOKEN_BYTES} UTF-8 bytes without NUL")
    out = torch.zeros(TOKEN_BYTES, dtype=torch.uint8)
    out[: len(raw)] = torch.tensor(list(raw), dtype=torch.uint8)
    return out


def decode_tokens(encoded: Tensor) -> List[str]:
    """The tokens of a (B, TOKEN_BYTES) uint8 batch (:func:`encode_token` per row)."""
    if encoded.ndim != 2 or encoded.shape[1] != TOKEN_BYTES or encoded.dtype != torch.uint8:
        raise ValueError(f"targets[{TOKEN_KEY!r}]: expected (B, {TOKEN_BYTES}) uint8, got {tuple(encoded.shape)}")
    return [bytes(row).rstrip(b"\0").decode("utf-8") for row in encoded.cpu().numpy()]


class SceneTokenTargetBuilder(AbstractTargetBuilder):
    """NAVSIM target builder: ``{TOKEN_KEY: encode_token(scene.scene_metadata.initial_token)}``."""

    def __init__(self) -> None:
        if AbstractTargetBuilder is not object:
            super().__init__()

    def get_unique_name(self) -> str:
        return "scene_token_target"

    def compute_targets(self, scene: Any) -> Dict[str, Tensor]:
        return {TOKEN_KEY: encode_token(scene.scene_metadata.initial_token)}


def scene_folder_source(scenes_dir: str) -> Callable[[str], Any]:
    """``load(token) -> MetricScene`` over a folder of our scene files (``manifest.json`` + ``*.scene.npz``)."""
    from navsim_drivedpo.evaluation.common import select_scenes
    from navsim_drivedpo.scenes.io import load_scene

    paths = {e.token: e.path for e in select_scenes(scenes_dir)}

    def load(token: str) -> Any:
        if token not in paths:
            raise KeyError(f"scene token {token!r} is not in {scenes_dir}")
        return load_scene(paths[token], with_sensors=False).metric

    return load


class RewardScorers:
    """token -> :class:`SceneScorer` of ``metric_set``, built once per scene on first use from ``load(token)``
    (a MetricScene) and kept (a scene scorer holds the scene's map raster and reference: a few MB); ``built``
    counts the scenes prepared so far."""

    def __init__(self, load: Callable[[str], Any], metric_set: str = "v1.1", backend: Optional[str] = None):
        self.load = load
        self.metric_set = metric_set
        self.backend = backend
        self.scorers: Dict[str, SceneScorer] = {}

    @property
    def built(self) -> int:
        return len(self.scorers)

    def __call__(self, token: str) -> SceneScorer:
        scorer = self.scorers.get(token)
        if scorer is None:
            scorer = SceneScorer(self.load(token), self.metric_set, backend=self.backend)
            self.scorers[token] = scorer
        return scorer


class OnlineRewardAgent(DriveDPOAgent):
    """A DriveDPO policy trained by REINFORCE on scorer rewards of its own sampled anchors (module docstring).

    scene_source: ``load(token) -> MetricScene`` (:func:`scene_folder_source`, or ``MetricCacheDir(dir).load``
    for a NAVSIM metric cache). metric_set: ``"v1.1"`` (PDMS) or ``"v2"`` (EPDMS, log replay). samples: anchors
    drawn per scene (with replacement) from the policy. seed: of the sampling generator. Other keywords go to
    :class:`~navsim_drivedpo.agent.DriveDPOAgent` (vocabulary, config, lr, ...); its ``loss`` objective is not
    used. After each :meth:`compute_loss`: ``last_rewards`` (B, samples) and ``last_indices`` (B, samples).
    """

    def __init__(
        self,
        scene_source: Callable[[str], Any],
        *,
        metric_set: str = "v1.1",
        samples: int = 64,
        seed: int = 0,
        backend: Optional[str] = None,
        **agent_kwargs: Any,
    ):
        super().__init__(**agent_kwargs)
        if int(samples) < 2:
            raise ValueError(f"samples: need at least 2 per scene (the baseline is their mean), got {samples}")
        self.samples = int(samples)
        self.reward_scorers = RewardScorers(scene_source, metric_set, backend)
        self.sampling_generator = torch.Generator().manual_seed(int(seed))
        self.last_rewards: Optional[Tensor] = None
        self.last_indices: Optional[Tensor] = None

    def get_target_builders(self) -> List[Any]:
        return [SceneTokenTargetBuilder()]

    def sample_rewards(self, tokens: Sequence[str], indices: np.ndarray) -> np.ndarray:
        """(B, S) float64 scores of the anchors ``indices`` (B, S) on each token's scene."""
        dt = float(self.anchor_sampling.interval_length)
        cands = self.vocabulary[indices]  # (B, S, T, 3) float64
        return np.stack([self.reward_scorers(t).rewards(c, dt) for t, c in zip(tokens, cands)])

    def compute_loss(
        self, features: Dict[str, Tensor], targets: Dict[str, Tensor], predictions: Dict[str, Tensor]
    ) -> Tensor:
        """REINFORCE with the per-scene mean reward as baseline; one scalar tensor."""
        log_probs = predictions["log_probs"]  # (B, N)
        probs = log_probs.detach().float().exp().cpu()
        idx = torch.multinomial(probs, self.samples, replacement=True, generator=self.sampling_generator)
        rewards = self.sample_rewards(decode_tokens(targets[TOKEN_KEY]), idx.numpy())
        r = torch.as_tensor(rewards, dtype=log_probs.dtype, device=log_probs.device)
        advantage = r - r.mean(dim=1, keepdim=True)
        idx = idx.to(log_probs.device)
        self.last_rewards, self.last_indices = r, idx
        return -(advantage * log_probs.gather(1, idx)).mean()


# ------------------------------------------------------------------------------------------- the loop
def build_samples(agent: DriveDPOAgent, scenes_dir: str) -> List[tuple]:
    """(features, targets) of every scene of ``scenes_dir`` through the agent's builders, as NAVSIM's Dataset."""
    from navsim_drivedpo.evaluation.common import select_scenes
    from navsim_drivedpo.scenes.io import load_scene

    out = []
    for e in select_scenes(scenes_dir):
        rec = load_scene(e.path)
        if rec.scene is None:
            raise ValueError(f"{e.path}: no sensor scene (metric-only scene files cannot be featurised)")
        feats: Dict[str, Tensor] = {}
        for b in agent.get_feature_builders():
            feats.update(b.compute_features(rec.scene.get_agent_input()))
        targs: Dict[str, Tensor] = {}
        for b in agent.get_target_builders():
            targs.update(b.compute_targets(rec.scene))
        out.append((feats, targs))
    return out


def collate(samples: Sequence[tuple]) -> tuple:
    """Stack a list of (features, targets) dicts into a batch (what torch's default collation does)."""
    feats = {k: torch.stack([s[0][k] for s in samples]) for k in samples[0][0]}
    targs = {k: torch.stack([s[1][k] for s in samples]) for k in samples[0][1]}
    return feats, targs


def training_step(agent: DriveDPOAgent, optimizer: Any, batch: tuple) -> float:
    """One step of NAVSIM's loop: forward, compute_loss, backward, optimizer step; returns the loss."""
    features, targets = batch
    optimizer.zero_grad(set_to_none=True)
    predictions = agent.forward(features)
    loss = agent.compute_loss(features, targets, predictions)
    loss.backward()
    optimizer.step()
    return float(loss.detach())


def measure_overhead(agent: OnlineRewardAgent, batch: tuple, steps: int = 10) -> Dict[str, float]:
    """Median CPU seconds of :func:`training_step` with the scorer's rewards (``with_scoring``) and with random
    rewards of the same shape in their place (``without_scoring``: the same step without scoring), alternating,
    after one untimed step of each (the scene scorers are then built and the kernels loaded); ``overhead`` is
    their difference and ``scoring`` the median CPU time of the reward call itself inside the scored steps."""
    optimizer = agent.get_optimizers()
    rng = np.random.default_rng(0)
    inner = agent.sample_rewards
    scoring: List[float] = []

    def scored(tokens: Sequence[str], indices: np.ndarray) -> np.ndarray:
        c = time.process_time()
        out = inner(tokens, indices)
        scoring.append(time.process_time() - c)
        return out

    def unscored(tokens: Sequence[str], indices: np.ndarray) -> np.ndarray:
        return rng.random(indices.shape)

    times: Dict[str, List[float]] = {"with_scoring": [], "without_scoring": []}
    for i in range(steps + 1):
        for key, fn in (("with_scoring", scored), ("without_scoring", unscored)):
            agent.sample_rewards = fn
            c = time.process_time()
            training_step(agent, optimizer, batch)
            if i:
                times[key].append(time.process_time() - c)
    del agent.sample_rewards  # back to the method
    out = {k: float(statistics.median(v)) for k, v in times.items()}
    out["overhead"] = out["with_scoring"] - out["without_scoring"]
    out["scoring"] = float(statistics.median(scoring[1:] or scoring))
    return out


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default=None, help="scene folder (default: a synthetic suite of --batch scenes)")
    ap.add_argument("--vocabulary", default=None, help="anchors .npy (default: the package's default vocabulary)")
    ap.add_argument("--metric-set", default="v1.1", choices=["v1.1", "v2"])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--measure", action="store_true", help="print the step time with and without scoring")
    a = ap.parse_args(argv)
    torch.manual_seed(0)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="online-reward-") as tmp:
        scenes = a.scenes
        if scenes is None:
            from navsim_drivedpo.synthetic.generator import generate_suite

            scenes = os.path.join(tmp, "scenes")
            generate_suite(scenes, a.batch, seed=0, progress=False)
        agent = OnlineRewardAgent(
            scene_folder_source(scenes),
            metric_set=a.metric_set,
            samples=a.samples,
            config={"preset": "light"},
            vocabulary_path=a.vocabulary,
            lr=1e-3,
        )
        agent.train()
        samples = build_samples(agent, scenes)
        batch = collate([samples[i % len(samples)] for i in range(a.batch)])
        optimizer = agent.get_optimizers()
        for step in range(a.steps):
            loss = training_step(agent, optimizer, batch)
            r = agent.last_rewards
            print(f"step {step}: loss {loss:+.4f}, mean reward {float(r.mean()):.4f} ({a.metric_set})")
        print(f"scene scorers built: {agent.reward_scorers.built} for {len(samples)} scenes")
        if a.measure:
            m = measure_overhead(agent, batch)
            print(
                f"CPU s per step (batch {a.batch}, {a.samples} samples per scene, {agent.num_anchors} anchors, "
                f"{a.metric_set}): with scoring {m['with_scoring'] * 1e3:.1f} ms, without "
                f"{m['without_scoring'] * 1e3:.1f} ms, overhead {m['overhead'] * 1e3:.1f} ms "
                f"({m['overhead'] / a.batch * 1e3:.2f} ms per scene); the reward call itself "
                f"{m['scoring'] * 1e3:.1f} ms ({m['scoring'] / a.batch * 1e3:.2f} ms per scene)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
