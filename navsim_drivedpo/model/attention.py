"""Multi-head attention that also runs under CPU autocast on every supported torch (2.0.1 .. 2.13).

``nn.MultiheadAttention`` has a fast path (``torch._native_multi_head_attention``) for self-attention at
inference: eval mode, or no input or parameter that needs a gradient (``torch.no_grad()`` validation, a frozen
reference policy).  torch 2.0.1 turns that path off under CUDA autocast only (its check is
``torch.is_autocast_enabled()``, which reads the CUDA state), so under ``torch.autocast("cpu", torch.bfloat16)``
the native kernel runs and mixes the bfloat16 projections that autocast makes inside it with the float32 biases:
``RuntimeError: expected scalar type BFloat16 but found Float``.  PyTorch Lightning turns precision
``16-mixed`` into ``bf16-mixed`` on a CPU accelerator, so this is what NAVSIM's ``run_training.py`` with
``trainer.params.accelerator=cpu`` meets in validation and in every DPO step (the frozen reference).

:func:`multihead_attention` calls the module unchanged outside CPU autocast (the same kernels, so float32 and
CUDA results are bit for bit those of ``nn.MultiheadAttention``).  Under CPU autocast it runs the module's
general path, ``F.multi_head_attention_forward`` with the module's own weights, whose projections, softmax and
matmuls autocast handles op by op -- the path ``nn.MultiheadAttention`` itself takes in training.
"""

from __future__ import annotations

from typing import Optional, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["cpu_autocast_enabled", "multihead_attention"]


def cpu_autocast_enabled() -> bool:
    """True inside ``torch.autocast("cpu", ...)`` (torch >= 2.4 spells it ``is_autocast_enabled("cpu")``;
    2.0 .. 2.3 have ``is_autocast_cpu_enabled()``, deprecated later)."""
    try:
        return bool(torch.is_autocast_enabled("cpu"))
    except TypeError:
        return bool(torch.is_autocast_cpu_enabled())


def multihead_attention(
    mha: nn.MultiheadAttention,
    query: Tensor,
    key: Tensor,
    value: Tensor,
    key_padding_mask: Optional[Tensor] = None,
    need_weights: bool = False,
    attn_mask: Optional[Tensor] = None,
) -> Tuple[Tensor, Optional[Tensor]]:
    """``mha(query, key, value, ...)``, safe under CPU autocast.

    Args:
        mha: the attention module (its weights, heads, dropout, ``batch_first`` are used as they are).
        query: (B, L, E) if ``mha.batch_first`` else (L, B, E); key / value: (B, S, E) / (S, B, E).
        key_padding_mask: (B, S) bool, True = ignore that key; attn_mask: (L, S) or (B * heads, L, S).

    Returns:
        (attention output, shaped like ``query``; the averaged weights (B, L, S) or None), as
        ``nn.MultiheadAttention.forward``.
    """
    if query.device.type != "cpu" or not cpu_autocast_enabled():
        return mha(query, key, value, key_padding_mask=key_padding_mask, need_weights=need_weights, attn_mask=attn_mask)
    batched = query.dim() == 3
    if mha.batch_first and batched:  # keep the identities, so self-attention keeps its one packed projection
        if key is value:
            if query is key:
                query = key = value = query.transpose(0, 1)
            else:
                query, key = query.transpose(0, 1), key.transpose(0, 1)
                value = key
        else:
            query, key, value = query.transpose(0, 1), key.transpose(0, 1), value.transpose(0, 1)
    separate = {}
    if not mha._qkv_same_embed_dim:
        separate = {
            "use_separate_proj_weight": True,
            "q_proj_weight": mha.q_proj_weight,
            "k_proj_weight": mha.k_proj_weight,
            "v_proj_weight": mha.v_proj_weight,
        }
    out, weights = F.multi_head_attention_forward(
        query,
        key,
        value,
        mha.embed_dim,
        mha.num_heads,
        mha.in_proj_weight,
        mha.in_proj_bias,
        mha.bias_k,
        mha.bias_v,
        mha.add_zero_attn,
        mha.dropout,
        mha.out_proj.weight,
        mha.out_proj.bias,
        training=mha.training,
        key_padding_mask=key_padding_mask,
        need_weights=need_weights,
        attn_mask=attn_mask,
        **separate,
    )
    if mha.batch_first and batched:
        out = out.transpose(0, 1)
    return out, weights
