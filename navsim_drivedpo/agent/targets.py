"""Target builders of the DriveDPO agent (NAVSIM v1.1 ``AbstractTargetBuilder`` API).

* :class:`TrajectoryTargetBuilder` -> ``trajectory`` (8, 3) float32: the human future
  ``scene.get_future_trajectory(8)`` (rear-axle poses at 0.5 ... 4.0 s, current ego frame; m, rad),
  TransFuser's target key.  When the anchors use another sampling (e.g. 40 poses at 0.1 s) it also
  gives ``anchor_trajectory`` (T, 3) float32: the human poses at the anchor timestamps, interpolated
  linearly in time from (0, 0, 0) at t = 0 with the heading unwrapped (heading left continuous).
* :class:`ScoreTargetBuilder` -> ``score_nc``, ``score_dac``, ``score_ddc``, ``score_ep``,
  ``score_ttc``, ``score_c``, ``score_pdms``: (N,) float32 per-anchor PDM sub-scores of the scene,
  looked up by the current-frame token ``scene.scene_metadata.initial_token`` in a *score source*:
  any object with ``.get(token) -> {"nc", "dac", "ddc", "ep", "ttc", "c", "pdms": (N,) arrays}``
  (``navsim_drivedpo.caches.PDMSCache(dir)`` is one; it is opened lazily, on the first lookup, from
  ``pdms_cache_path``).  ``ddc`` may be absent (then omitted); ``pdms`` absent is computed as
  NC * DAC * (5 EP + 5 TTC + 2 C) / 12.  A token the source lacks raises ``KeyError`` naming it.
  A source of NAVSIM v2 one-stage sub-scores (a cache with ``metric_set == "v2"``, or rows with ``lk``) gives
  ``score_nc``, ``score_dac``, ``score_ddc``, ``score_tlc``, ``score_ep``, ``score_ttc``, ``score_lk``,
  ``score_hc``, ``score_epdms`` and ``score_pdms`` = the EPDMS: the distillation and DPO objectives read
  ``score_pdms``, so they train on EPDMS unchanged (``scoring.metric_sets``).
  A source that knows its vocabulary (``vocab_hash``: a ``PDMSCache``) is checked against the agent's
  ``vocabulary_sha256`` (``anchors.vocabulary.vocabulary_hash``) on first use: a cache built for another
  vocabulary -- even one of the same size -- raises ``VocabularyMismatchError`` naming both hashes and files.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Optional

import numpy as np
import torch
from torch import Tensor

from ..anchors.resample import interpolation_matrix, resample_poses
from ..scoring.metric_sets import SCORE_KEY, SCORE_TARGET, V1_1, get_metric_set
from ._navsim import AbstractTargetBuilder

__all__ = ["TrajectoryTargetBuilder", "ScoreTargetBuilder", "SCORE_KEYS", "open_pdms_cache"]

#: sub-score keys of a score source row, in NAVSIM v1.1 PDMResults terms: no-at-fault collisions,
#: drivable-area compliance, driving-direction compliance, ego progress, time to collision,
#: comfort, and the PDM score
SCORE_KEYS = V1_1.names + (SCORE_KEY,)  # scoring.metric_sets


class TrajectoryTargetBuilder(AbstractTargetBuilder):
    """Human future trajectory targets; see the module docstring.

    Args:
        anchor_num_poses, anchor_interval: the anchor sampling (e.g. 40, 0.1); ``anchor_trajectory`` is
            added when it differs from 8 poses at 0.5 s.
    """

    def __init__(self, anchor_num_poses: int = 8, anchor_interval: float = 0.5):
        super().__init__()
        self.anchor_num_poses = int(anchor_num_poses)
        self.anchor_interval = float(anchor_interval)
        self.dense = not (self.anchor_num_poses == 8 and abs(self.anchor_interval - 0.5) < 1e-9)
        self._W = interpolation_matrix(8, 0.5, self.anchor_num_poses, self.anchor_interval) if self.dense else None

    def get_unique_name(self) -> str:
        if not self.dense:
            return "drivedpo_trajectory_target"
        return f"drivedpo_trajectory_target_{self.anchor_num_poses}x{int(round(self.anchor_interval * 1000))}ms"

    def compute_targets(self, scene) -> Dict[str, Tensor]:
        poses = np.asarray(scene.get_future_trajectory(8).poses, dtype=np.float64)
        if poses.shape != (8, 3):
            raise ValueError(
                f"scene {scene.scene_metadata.initial_token}: human future trajectory must be (8, 3), got {poses.shape}"
            )
        out = {"trajectory": torch.from_numpy(poses.astype(np.float32))}
        if self.dense:
            dense = resample_poses(poses, 0.5, self.anchor_num_poses, self.anchor_interval, wrap=False, W=self._W)
            out["anchor_trajectory"] = torch.from_numpy(dense.astype(np.float32))
        return out


def open_pdms_cache(path: str):
    """``navsim_drivedpo.caches.open_verified(path)`` (shard checksums, checked index, scorer version; the
    vocabulary is checked by the builder), with a clear error when that module is unavailable."""
    try:
        from ..caches import open_verified  # type: ignore
    except ImportError as e:
        raise RuntimeError(
            f"pdms_cache_path={path!r}: navsim_drivedpo.caches.PDMSCache is not available ({e}); "
            "pass a score source object with .get(token) instead"
        ) from None
    return open_verified(path)


class ScoreTargetBuilder(AbstractTargetBuilder):
    """Per-anchor PDM sub-score targets from a score source; see the module docstring.

    Args:
        num_anchors: N, the vocabulary size every row must match.
        source: a score source object (``.get(token)``); or
        pdms_cache_path: a directory opened lazily with :func:`open_pdms_cache` (or ``opener``).
        vocabulary_sha256: the vocabulary's identity (``anchors.vocabulary.vocabulary_hash``); its first 12
            hex digits go into the unique name, so cached targets of different vocabularies never mix, and a
            score source with a ``vocab_hash`` (a PDMS cache) must carry the same hash.
        vocabulary_source: names the vocabulary (its file) in that error.
    """

    def __init__(
        self,
        num_anchors: int,
        source: Any = None,
        pdms_cache_path: Optional[str] = None,
        vocabulary_sha256: str = "",
        opener: Callable[[str], Any] = open_pdms_cache,
        vocabulary_source: str = "",
    ):
        super().__init__()
        if source is None and not pdms_cache_path:
            raise ValueError("ScoreTargetBuilder needs a score source or a pdms_cache_path")
        self.num_anchors = int(num_anchors)
        self.pdms_cache_path = pdms_cache_path
        self.vocabulary_sha256 = vocabulary_sha256
        self.vocabulary_source = vocabulary_source
        self._source = source
        self._opener = opener
        self._checked = False

    def get_unique_name(self) -> str:
        return f"drivedpo_scores_{self.vocabulary_sha256[:12] or 'unknown'}"

    @property
    def source(self):
        if self._source is None:
            self._source = self._opener(self.pdms_cache_path)
        if not self._checked:
            self._check_vocabulary(self._source)
            self._checked = True
        return self._source

    def _check_vocabulary(self, source: Any) -> None:
        """A source recording its vocabulary hash (``PDMSCache.vocab_hash``) must be the agent's vocabulary."""
        cached = getattr(source, "vocab_hash", None)
        if not self.vocabulary_sha256 or not isinstance(cached, str):
            return
        if cached != self.vocabulary_sha256:
            from ..common.errors import VocabularyMismatchError

            where = getattr(source, "dir", None) or self.pdms_cache_path or type(source).__name__
            raise VocabularyMismatchError(
                self.vocabulary_sha256,
                f"the agent's vocabulary {self.vocabulary_source or '(array)'}",
                cached,
                f"PDMS cache {where}",
                f"ScoreTargetBuilder({self._describe()}): score cache built for another vocabulary",
            )

    def __getstate__(self):  # do not ship an open cache to worker processes
        state = self.__dict__.copy()
        if self.pdms_cache_path:
            state["_source"] = None
            state["_checked"] = False
        return state

    def _describe(self) -> str:
        return (
            f"pdms_cache_path={self.pdms_cache_path!r}"
            if self.pdms_cache_path
            else f"score source {type(self._source).__name__}"
        )

    def compute_targets(self, scene) -> Dict[str, Tensor]:
        token = scene.scene_metadata.initial_token
        try:
            row = self.source.get(token)
        except KeyError:
            row = None
        if row is None:
            raise KeyError(f"no per-anchor PDM scores for token {token!r} in {self._describe()}")
        out: Dict[str, Tensor] = {}
        ms = self._metric_set(row)
        required = ms.score_inputs
        keys = ms.names + tuple(dict.fromkeys((ms.score_name, SCORE_KEY)))  # v1.1: its names + pdms
        for key in keys:
            if key not in row or row[key] is None:
                if key in required:
                    raise KeyError(
                        f"per-anchor scores of token {token!r} lack {key!r} (have {sorted(row)}) in {self._describe()}"
                    )
                continue
            arr = np.asarray(row[key], dtype=np.float32).reshape(-1)
            if arr.shape[0] != self.num_anchors:
                raise ValueError(
                    f"per-anchor scores of token {token!r}: {key!r} has {arr.shape[0]} entries, the vocabulary has "
                    f"{self.num_anchors} anchors ({self._describe()}; scores computed for another vocabulary?)"
                )
            out[f"score_{key}"] = torch.from_numpy(arr.copy())
        if SCORE_TARGET not in out:
            out[SCORE_TARGET] = ms.score({k: out[f"score_{k}"] for k in required})
        return out

    def _metric_set(self, row: Any):
        """The source's metric set (``PDMSCache.metric_set``), else v2 when the row has v2-only metrics."""
        name = getattr(self.source, "metric_set", None)
        if not isinstance(name, str):
            name = "v2" if isinstance(row, dict) and "lk" in row and "c" not in row else "v1.1"
        return get_metric_set(name)
