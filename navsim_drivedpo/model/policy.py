"""DriveDPO policy: a categorical distribution over a fixed trajectory-anchor vocabulary.

Pipeline of :meth:`DriveDPOPolicy.forward`::

    features --TransfuserStyleBackbone--> memory (B, M + 1, d)   [M BEV scene tokens | ego token]
    vocabulary (N, T, 3) --AnchorTokenizer--> anchor tokens (N, d)   (once per forward)
        --expand--> queries (B, N, d)
    queries x memory --AnchorDecoder (cross-attention + FFN layers)--> (B, N, d)
        --policy head MLP--> logits (B, N) --log_softmax--> log pi(anchor | scene)

Anchor tokens do not depend on the sample, so they are computed once per forward from the
vocabulary buffer and expanded (a view, no copy) over the batch.

Decoder self-attention.  A standard decoder layer lets the queries attend to each other; with
N = 8192 anchor queries that is an 8192 x 8192 attention map per head and sample, so it is OFF
by default (``decoder_self_attention=False``): each layer is then cross-attention from the anchor
queries to the scene/ego tokens followed by the FFN (post-norm, as ``nn.TransformerDecoderLayer``).
Every anchor is scored independently given the scene, and the network has no parameter whose
shape depends on N, so the vocabulary can be swapped (any N, same T) with
:meth:`DriveDPOPolicy.set_vocabulary`.

Frames: anchors and the output trajectory are (x, y, heading) in the current ego rear-axle frame,
x forward, y left, metres, heading in rad; pose k is at t = (k + 1) * interval (0.5 s for the
NAVSIM v1.1 8-pose sampling).
"""

from __future__ import annotations

from typing import Dict, Optional, Union

import numpy as np
import torch
from torch import Tensor, nn

from .anchor_tokenizer import AnchorTokenizer, as_vocabulary_tensor, make_synthetic_vocabulary
from .attention import cpu_autocast_enabled, multihead_attention
from .backbone import TransfuserStyleBackbone
from .config import DriveDPOModelConfig

__all__ = ["AnchorDecoderLayer", "AnchorDecoder", "DriveDPOPolicy", "count_parameters"]


class AnchorDecoderLayer(nn.TransformerDecoderLayer):
    """``nn.TransformerDecoderLayer`` (batch_first) whose self-attention block is optional.

    With ``self_attention=False`` the ``self_attn`` / ``norm1`` / ``dropout1`` sub-modules are not
    created and the layer computes (post-norm)::

        x = norm2(x + dropout2(CrossAttn(x, memory)))
        x = norm3(x + dropout3(FFN(x)))

    With ``self_attention=True`` it is exactly the parent layer, except under CPU autocast, where the same
    computation runs with :func:`~.attention.multihead_attention` (the parent's self-attention would take
    torch 2.0.1's native fast path at inference, which fails there).  Shapes: tgt (B, N, d),
    memory (B, S, d) -> (B, N, d).
    """

    def __init__(
        self, d_model: int, nhead: int, dim_feedforward: int, dropout: float = 0.0, self_attention: bool = False
    ):
        super().__init__(d_model, nhead, dim_feedforward=dim_feedforward, dropout=dropout, batch_first=True)
        self.use_self_attention = bool(self_attention)
        if not self.use_self_attention:
            del self.self_attn, self.norm1, self.dropout1

    def forward(  # type: ignore[override]
        self,
        tgt: Tensor,
        memory: Tensor,
        tgt_mask: Optional[Tensor] = None,
        memory_mask: Optional[Tensor] = None,
        tgt_key_padding_mask: Optional[Tensor] = None,
        memory_key_padding_mask: Optional[Tensor] = None,
        tgt_is_causal: bool = False,
        memory_is_causal: bool = False,
    ) -> Tensor:
        if self.use_self_attention and not (tgt.device.type == "cpu" and cpu_autocast_enabled()):
            return super().forward(
                tgt,
                memory,
                tgt_mask,
                memory_mask,
                tgt_key_padding_mask,
                memory_key_padding_mask,
                tgt_is_causal,
                memory_is_causal,
            )
        x = tgt
        if self.norm_first:
            if self.use_self_attention:
                x = x + self.dropout1(self._self(self.norm1(x), tgt_mask, tgt_key_padding_mask))
            x = x + self.dropout2(self._cross(self.norm2(x), memory, memory_mask, memory_key_padding_mask))
            return x + self.dropout3(self._ffn(self.norm3(x)))
        if self.use_self_attention:
            x = self.norm1(x + self.dropout1(self._self(x, tgt_mask, tgt_key_padding_mask)))
        x = self.norm2(x + self.dropout2(self._cross(x, memory, memory_mask, memory_key_padding_mask)))
        return self.norm3(x + self.dropout3(self._ffn(x)))

    def _self(self, x: Tensor, mask: Optional[Tensor], kpm: Optional[Tensor]) -> Tensor:
        return multihead_attention(self.self_attn, x, x, x, attn_mask=mask, key_padding_mask=kpm)[0]

    def _cross(self, x: Tensor, mem: Tensor, mask: Optional[Tensor], kpm: Optional[Tensor]) -> Tensor:
        return multihead_attention(self.multihead_attn, x, mem, mem, attn_mask=mask, key_padding_mask=kpm)[0]

    def _ffn(self, x: Tensor) -> Tensor:
        return self.linear2(self.dropout(self.activation(self.linear1(x))))


class AnchorDecoder(nn.TransformerDecoder):
    """``nn.TransformerDecoder`` stack of :class:`AnchorDecoderLayer` (batch_first).

    The parent's ``forward`` reads ``layers[0].self_attn``, which does not exist when self-attention
    is off, so this forward simply applies the layers in turn (plus the optional final norm).
    """

    def forward(self, tgt: Tensor, memory: Tensor, memory_key_padding_mask: Optional[Tensor] = None) -> Tensor:  # type: ignore[override]
        x = tgt
        for layer in self.layers:
            x = layer(x, memory, memory_key_padding_mask=memory_key_padding_mask)
        return self.norm(x) if self.norm is not None else x


class DriveDPOPolicy(nn.Module):
    """Scene-conditioned categorical policy over N trajectory anchors.

    Args:
        config: model hyper-parameters (default: paper config :class:`DriveDPOModelConfig`).
        vocabulary: (N, T, 3) anchors (x [m], y [m], heading [rad], ego rear-axle frame), tensor
            or numpy array.  ``None`` builds a deterministic synthetic placeholder of shape
            (config.num_anchors, config.num_poses, 3) (:func:`make_synthetic_vocabulary`) -- meant
            to be overwritten by ``load_state_dict`` of a checkpoint or :meth:`set_vocabulary`.

    Expected ``features`` (batched; NAVSIM TransFuser ``transfuser_feature`` keys):

    * ``camera_feature``: (B, 3, 256, 1024) float RGB in [0, 1] (only read when ``use_camera``);
    * ``lidar_feature``: (B, C, 256, 256) float BEV histogram in [0, 1], C = ``lidar_channels``;
    * ``status_feature``: (B, 8) float = command one-hot (4) | velocity (2) [m/s] | accel (2) [m/s^2].

    Other spatial sizes are resampled to the configured ones.  See :meth:`forward` for outputs.
    """

    def __init__(
        self, config: Optional[DriveDPOModelConfig] = None, vocabulary: Union[Tensor, np.ndarray, None] = None
    ):
        super().__init__()
        self.config = config = config if config is not None else DriveDPOModelConfig()
        if vocabulary is None:
            vocab = make_synthetic_vocabulary(config.num_anchors, config.num_poses, config.pose_interval)
        else:
            vocab = as_vocabulary_tensor(vocabulary)
        self.backbone = TransfuserStyleBackbone(config)
        self.anchor_tokenizer = AnchorTokenizer(
            vocab,
            d_model=config.d_model,
            num_bands=config.fourier_bands,
            include_input=config.fourier_include_input,
            norm_center=config.anchor_norm_center,
            norm_scale=config.anchor_norm_scale,
            hidden_dim=config.anchor_mlp_hidden,
        )
        layer = AnchorDecoderLayer(
            config.d_model,
            config.decoder_heads,
            config.d_ffn,
            dropout=config.decoder_dropout,
            self_attention=config.decoder_self_attention,
        )
        self.decoder = AnchorDecoder(layer, num_layers=config.decoder_layers)
        self.policy_head = nn.Sequential(
            nn.Linear(config.d_model, config.head_hidden), nn.ReLU(inplace=True), nn.Linear(config.head_hidden, 1)
        )

    # ------------------------------------------------------------------------------------------
    @property
    def vocabulary(self) -> Tensor:
        """The (N, T, 3) anchor buffer (ego rear-axle frame, m / rad)."""
        return self.anchor_tokenizer.vocabulary

    @property
    def num_anchors(self) -> int:
        return self.anchor_tokenizer.num_anchors

    @property
    def num_poses(self) -> int:
        return self.anchor_tokenizer.num_poses

    def set_vocabulary(self, vocabulary: Union[Tensor, np.ndarray]) -> None:
        """Swap the anchor vocabulary (any N, same T); no parameter depends on N."""
        self.anchor_tokenizer.set_vocabulary(vocabulary)

    def anchor_tokens(self) -> Tensor:
        """(N, d) tokens of the whole vocabulary."""
        return self.anchor_tokenizer()

    # ------------------------------------------------------------------------------------------
    def forward(self, features: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """Score every anchor for every sample.

        Returns a dict with
            ``logits``       (B, N) float, unnormalised scores;
            ``log_probs``    (B, N) float, ``log_softmax(logits)`` = log pi(anchor | scene);
            ``probs``        (B, N) float, ``softmax(logits)`` (rows sum to 1);
            ``anchor_index`` (B,) int64, argmax anchor;
            ``trajectory``   (B, T, 3) float, ``vocabulary[anchor_index]`` (x, y, heading).
        """
        scene = self.backbone(features)
        memory = scene["memory"]  # (B, M + 1, d)
        batch = memory.shape[0]
        tokens = self.anchor_tokenizer()  # (N, d): once per forward, shared by the batch
        queries = tokens.unsqueeze(0).expand(batch, -1, -1)  # (B, N, d), a view
        decoded = self.decoder(queries, memory)
        logits = self.policy_head(decoded).squeeze(-1)  # (B, N)
        log_probs = torch.log_softmax(logits, dim=-1)
        index = logits.argmax(dim=-1)
        return {
            "logits": logits,
            "log_probs": log_probs,
            "probs": log_probs.exp(),
            "anchor_index": index,
            "trajectory": self.vocabulary[index],
        }


def count_parameters(module: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable) parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
