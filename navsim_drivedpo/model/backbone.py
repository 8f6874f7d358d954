"""TransFuser-style camera + LiDAR backbone producing scene tokens and an ego-status token.

Structure (after NAVSIM v1.1 ``navsim/agents/transfuser/transfuser_backbone.py``; our own code):

* image encoder: ResNet on the stitched front camera ``camera_feature`` (B, 3, 256, 1024), RGB in
  [0, 1] (cam_l0 | cam_f0 | cam_r0, as NAVSIM's ``TransfuserFeatureBuilder`` makes it);
* LiDAR encoder: ResNet on the BEV histogram ``lidar_feature`` (B, C, 256, 256), C = 1 (or 2 with
  the ground plane), covering x, y in [-32, 32] m of the ego rear-axle frame at 0.25 m / pixel,
  values = point counts clipped at 5, divided by 5.  As in NAVSIM's builder (``np.histogramdd``
  over (x, y)), rows index x (row 0 = x near -32 m) and columns index y (column 0 = y near
  -32 m); the network treats the grid as an image, so this only has to be consistent;
* after each encoder stage in ``fusion_stages`` both maps are avg-pooled to a fixed anchor grid
  (image 8x32, LiDAR 8x8 by default), the LiDAR tokens are projected to the image width (1x1
  conv), both token sets (+ a learned positional embedding) go through GPT blocks (pre-LN
  self-attention + MLP), and the outputs are projected back, bilinearly upsampled to each
  branch's resolution and added residually to the branch;
* the final (stride 32) LiDAR/BEV map is projected to ``d_model`` (1x1 conv), optionally
  avg-pooled to ``bev_token_grid``, and flattened row-major into M scene tokens
  (M = 8 * 8 = 64 by default);
* ``status_feature`` (B, 8) = driving command one-hot (left, straight, right, unknown) (4) +
  ego velocity (vx, vy) [m/s] (2) + ego acceleration (ax, ay) [m/s^2] (2), all in the ego frame
  (NAVSIM TransFuser's ``status_feature``), is embedded by a Linear layer into one ego token;
* a learned positional embedding of size (M + 1, d_model) is added to [scene tokens | ego token].

With ``use_camera=False`` there is no image encoder: the fusion blocks then run self-attention
over the LiDAR anchor tokens only (global context for the BEV branch) and ``camera_feature`` is
not read.

Inputs of other spatial sizes than the configured ones are resampled inside :meth:`forward`
(camera: bilinear; LiDAR: ``area`` when shrinking, which keeps histogram densities, bilinear when
enlarging), so NAVSIM's full-size ``transfuser_feature`` cache can feed the light config.
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .attention import multihead_attention
from .config import DriveDPOModelConfig
from .resnet import ResNet, build_resnet, load_resnet_weights, resnet_output_size

__all__ = ["GPTBlock", "FusionTransformer", "TransfuserStyleBackbone"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


class GPTBlock(nn.Module):
    """Pre-LayerNorm transformer block: x + Attn(LN(x)); x + MLP(LN(x)).  (B, n, C) -> (B, n, C).

    The self-attention goes through :func:`~.attention.multihead_attention` (safe under CPU autocast)."""

    def __init__(self, dim: int, heads: int, expansion: int, dropout: float):
        super().__init__()
        self.ln1 = nn.LayerNorm(dim)
        self.attn = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.drop = nn.Dropout(dropout)
        self.ln2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(
            nn.Linear(dim, expansion * dim), nn.ReLU(inplace=True), nn.Linear(expansion * dim, dim), nn.Dropout(dropout)
        )

    def forward(self, x: Tensor) -> Tensor:
        h = self.ln1(x)
        x = x + self.drop(multihead_attention(self.attn, h, h, h)[0])
        return x + self.mlp(self.ln2(x))


class FusionTransformer(nn.Module):
    """GPT over a fixed-length token set with a learned positional embedding (B, n, C) -> (B, n, C)."""

    def __init__(self, dim: int, num_tokens: int, layers: int, heads: int, expansion: int, dropout: float):
        super().__init__()
        self.pos_emb = nn.Parameter(torch.zeros(1, num_tokens, dim))
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.Sequential(*[GPTBlock(dim, heads, expansion, dropout) for _ in range(layers)])
        self.ln_f = nn.LayerNorm(dim)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, mean=0.0, std=0.02)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        nn.init.normal_(self.pos_emb, std=0.02)

    def forward(self, tokens: Tensor) -> Tensor:
        return self.ln_f(self.blocks(self.drop(tokens + self.pos_emb)))


def _map_to_tokens(x: Tensor) -> Tensor:
    """(B, C, H, W) -> (B, H*W, C), row-major."""
    return x.flatten(2).transpose(1, 2)


def _tokens_to_map(t: Tensor, h: int, w: int) -> Tensor:
    """(B, H*W, C) -> (B, C, H, W)."""
    return t.transpose(1, 2).reshape(t.shape[0], t.shape[2], h, w)


def _resize(x: Tensor, size: Tuple[int, int], histogram: bool = False) -> Tensor:
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    shrink = x.shape[-2] >= size[0] and x.shape[-1] >= size[1]
    if histogram and shrink:
        return F.interpolate(x, size=size, mode="area")
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class TransfuserStyleBackbone(nn.Module):
    """Camera + LiDAR (or LiDAR-only) encoder with multi-scale transformer fusion.

    Args:
        config: :class:`DriveDPOModelConfig`; uses the sensor, encoder, fusion and ``d_model`` fields.

    Attributes:
        num_scene_tokens: M, the number of BEV scene tokens.
        token_grid: (rows, cols) of the scene-token grid (M = rows * cols).
    """

    def __init__(self, config: DriveDPOModelConfig):
        super().__init__()
        self.config = config
        c = config
        self.use_camera = bool(c.use_camera)

        self.lidar_encoder: ResNet = build_resnet(
            c.lidar_arch,
            in_channels=c.lidar_channels,
            width_mult=c.lidar_width_mult,
            num_classes=0,
            stem_maxpool=c.lidar_stem_maxpool,
        )
        if c.lidar_backbone_weights:
            load_resnet_weights(self.lidar_encoder, c.lidar_backbone_weights, prefix=c.lidar_backbone_weights_prefix)

        self.image_encoder: Optional[ResNet] = None
        if self.use_camera:
            self.image_encoder = build_resnet(
                c.image_arch,
                in_channels=3,
                width_mult=c.image_width_mult,
                num_classes=0,
                stem_maxpool=c.image_stem_maxpool,
            )
            if c.image_backbone_weights:
                load_resnet_weights(
                    self.image_encoder, c.image_backbone_weights, prefix=c.image_backbone_weights_prefix
                )
            self.register_buffer("img_mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
            self.register_buffer("img_std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
            self.avgpool_img = nn.AdaptiveAvgPool2d((c.img_vert_anchors, c.img_horz_anchors))
        self.avgpool_lidar = nn.AdaptiveAvgPool2d((c.lidar_vert_anchors, c.lidar_horz_anchors))

        n_img = c.img_vert_anchors * c.img_horz_anchors if self.use_camera else 0
        n_lidar = c.lidar_vert_anchors * c.lidar_horz_anchors
        self.fusion = nn.ModuleDict()
        self.lidar_to_img = nn.ModuleDict()
        self.img_to_lidar = nn.ModuleDict()
        for stage in c.fusion_stages:
            i = stage - 1
            c_lid = self.lidar_encoder.stage_channels[i]
            dim = self.image_encoder.stage_channels[i] if self.use_camera else c_lid
            if dim % c.gpt_heads:
                raise ValueError(f"fusion width {dim} at stage {stage} is not divisible by gpt_heads={c.gpt_heads}")
            key = str(stage)
            self.fusion[key] = FusionTransformer(
                dim, n_img + n_lidar, c.gpt_layers, c.gpt_heads, c.gpt_block_exp, c.gpt_dropout
            )
            if self.use_camera:
                self.lidar_to_img[key] = nn.Conv2d(c_lid, dim, kernel_size=1)
                self.img_to_lidar[key] = nn.Conv2d(dim, c_lid, kernel_size=1)

        native = (
            resnet_output_size(c.lidar_height, c.lidar_stem_maxpool),
            resnet_output_size(c.lidar_width, c.lidar_stem_maxpool),
        )
        self.token_grid: Tuple[int, int] = tuple(c.bev_token_grid) if c.bev_token_grid is not None else native
        self.num_scene_tokens = self.token_grid[0] * self.token_grid[1]
        self.bev_proj = nn.Conv2d(self.lidar_encoder.stage_channels[3], c.d_model, kernel_size=1)
        self.status_encoder = nn.Linear(c.status_dim, c.d_model)
        self.token_pos_emb = nn.Parameter(torch.zeros(1, self.num_scene_tokens + 1, c.d_model))
        nn.init.normal_(self.token_pos_emb, std=0.02)

    # ------------------------------------------------------------------------------------------
    def _fuse(self, stage: int, img: Optional[Tensor], lid: Tensor) -> Tuple[Optional[Tensor], Tensor]:
        key = str(stage)
        c = self.config
        lid_pool = self.avgpool_lidar(lid)
        if img is None:
            out = self.fusion[key](_map_to_tokens(lid_pool))
            lid_out = _tokens_to_map(out, c.lidar_vert_anchors, c.lidar_horz_anchors)
            return None, lid + F.interpolate(lid_out, size=lid.shape[-2:], mode="bilinear", align_corners=False)
        img_pool = self.avgpool_img(img)
        lid_pool = self.lidar_to_img[key](lid_pool)
        n_img = c.img_vert_anchors * c.img_horz_anchors
        out = self.fusion[key](torch.cat((_map_to_tokens(img_pool), _map_to_tokens(lid_pool)), dim=1))
        img_out = _tokens_to_map(out[:, :n_img], c.img_vert_anchors, c.img_horz_anchors)
        lid_out = self.img_to_lidar[key](_tokens_to_map(out[:, n_img:], c.lidar_vert_anchors, c.lidar_horz_anchors))
        img = img + F.interpolate(img_out, size=img.shape[-2:], mode="bilinear", align_corners=False)
        lid = lid + F.interpolate(lid_out, size=lid.shape[-2:], mode="bilinear", align_corners=False)
        return img, lid

    def forward(self, features: Dict[str, Tensor]) -> Dict[str, Tensor]:
        """Encode one batch.

        Args:
            features: ``lidar_feature`` (B, C, H_l, W_l) float, ``status_feature`` (B, 8) float and,
                when ``use_camera``, ``camera_feature`` (B, 3, H_c, W_c) float RGB in [0, 1].

        Returns:
            ``scene_tokens`` (B, M, d), ``ego_token`` (B, 1, d) (both with positional embedding),
            ``memory`` (B, M + 1, d) = [scene_tokens | ego_token], and ``bev_feature_map``
            (B, C4, h, w), the final fused LiDAR/BEV map before projection.
        """
        c = self.config
        lidar = features["lidar_feature"]
        status = features["status_feature"]
        if lidar.dim() != 4 or lidar.shape[1] != c.lidar_channels:
            raise ValueError(f"lidar_feature must be (B, {c.lidar_channels}, H, W), got {tuple(lidar.shape)}")
        if status.dim() != 2 or status.shape[1] != c.status_dim:
            raise ValueError(f"status_feature must be (B, {c.status_dim}), got {tuple(status.shape)}")
        lidar = _resize(lidar.float(), (c.lidar_height, c.lidar_width), histogram=True)

        img: Optional[Tensor] = None
        if self.use_camera:
            if "camera_feature" not in features:
                raise KeyError("use_camera=True but features has no 'camera_feature'")
            cam = features["camera_feature"].float()
            if cam.dim() != 4 or cam.shape[1] != 3:
                raise ValueError(f"camera_feature must be (B, 3, H, W), got {tuple(cam.shape)}")
            cam = _resize(cam, (c.camera_height, c.camera_width))
            if c.image_normalize:
                cam = (cam - self.img_mean) / self.img_std
            img = self.image_encoder.forward_stem(cam)

        lid = self.lidar_encoder.forward_stem(lidar)
        for idx in range(4):
            lid = self.lidar_encoder.stages[idx](lid)
            if img is not None:
                img = self.image_encoder.stages[idx](img)
            if (idx + 1) in c.fusion_stages:
                img, lid = self._fuse(idx + 1, img, lid)

        bev = self.bev_proj(lid)
        if tuple(bev.shape[-2:]) != self.token_grid:
            bev = F.adaptive_avg_pool2d(bev, self.token_grid)
        scene = _map_to_tokens(bev)  # (B, M, d)
        ego = self.status_encoder(status.float()).unsqueeze(1)  # (B, 1, d)
        memory = torch.cat((scene, ego), dim=1) + self.token_pos_emb
        m = self.num_scene_tokens
        return {"scene_tokens": memory[:, :m], "ego_token": memory[:, m:], "memory": memory, "bev_feature_map": lid}
