"""3DETR's masked encoder: a PointNet++ set abstraction, then transformer layers whose
attention is limited to points within a radius, with a second set abstraction after the first.

In: xyz (B, N, 3) and colour features (B, N, 3). Out: encoder points (B, M, 3) and features
(B, M, D), M = ``interim_points``.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.profiler import record_function

from .config import ModelConfig
from .ops import ball_query, furthest_point_sample, gather


def shared_mlp(widths: list[int]) -> nn.Sequential:
    layers = []
    for a, b in zip(widths[:-1], widths[1:]):
        layers += [nn.Conv2d(a, b, 1, bias=False), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """FPS to ``npoint`` centres, ball query, shared MLP on (xyz / radius, features), max-pool."""

    def __init__(self, npoint: int, radius: float, nsample: int, widths: list[int]):
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.mlp = shared_mlp(widths)

    def forward(self, xyz, features, idx=None):
        if idx is None:
            idx = furthest_point_sample(xyz, self.npoint)
        centres = gather(xyz, idx)
        nb = ball_query(xyz, centres, self.radius, self.nsample)  # (B, M, k)
        local = (gather(xyz, nb) - centres[:, :, None, :]) / self.radius
        grouped = torch.cat([local, gather(features, nb)], -1) if features is not None else local
        x = self.mlp(grouped.permute(0, 3, 1, 2))  # (B, C, M, k)
        return centres, x.max(-1).values.transpose(1, 2), idx


class EncoderLayer(nn.Module):
    """Pre-norm transformer encoder layer (3DETR's ``normalize_before``)."""

    def __init__(self, dim: int, heads: int, ffn: int, dropout: float, attention_dropout: float | None = None):
        super().__init__()
        attn_p = dropout if attention_dropout is None else attention_dropout
        self.attn = nn.MultiheadAttention(dim, heads, dropout=attn_p, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(dim, ffn), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ffn, dim))
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.drop1, self.drop2 = nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, x, mask=None):
        h = self.norm1(x)
        x = x + self.drop1(self.attn(h, h, h, attn_mask=mask, need_weights=False)[0])
        return x + self.drop2(self.ff(self.norm2(x)))


def radius_mask(xyz: torch.Tensor, radius: float, heads: int) -> torch.Tensor:
    """(B * heads, N, N) boolean mask: True where a point may not attend (farther than radius)."""
    far = torch.cdist(xyz, xyz) >= radius
    return far.repeat_interleave(heads, 0)


class MaskedEncoder(nn.Module):
    def __init__(self, cfg: ModelConfig, in_features: int = 3):
        super().__init__()
        d = cfg.enc_dim
        self.cfg = cfg
        self.preenc = SetAbstraction(cfg.preenc_points, cfg.preenc_radius, cfg.preenc_nsample,
                                     [3 + in_features, 64, 128, d])
        self.layers = nn.ModuleList(EncoderLayer(d, cfg.enc_heads, cfg.enc_ffn, cfg.enc_dropout, cfg.attention_dropout)
                                    for _ in range(cfg.enc_layers))
        self.interim = SetAbstraction(cfg.interim_points, cfg.interim_radius, cfg.interim_nsample, [3 + d, d, d, d])
        self.norm = nn.LayerNorm(d)
        self.project = nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, cfg.dec_dim))

    def forward(self, xyz, features):
        xyz, x, _ = self.preenc(xyz, features)
        for k, layer in enumerate(self.layers):
            r = self.cfg.mask_radius[min(k, len(self.cfg.mask_radius) - 1)]
            with record_function("encoder attention"):
                x = layer(x, radius_mask(xyz, r, self.cfg.enc_heads))
            if k == 0:
                xyz, x, _ = self.interim(xyz, x)
        return xyz, self.project(self.norm(x))
