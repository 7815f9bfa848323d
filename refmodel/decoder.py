"""3DETR's decoder with Fourier query embeddings, the part heads, and the paper's refiner.

Queries sit at points of the encoder's cloud chosen by furthest point sampling (so 128 in
training and 512 at test work with the same weights). Every decoder layer's output, after a
shared LayerNorm, feeds the same 13 part heads; the refiner repeats the decoder on the last
layer's features plus an embedding of the predicted centre and predicts residuals.
"""
from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from .boxes import corners, rotation_from_6d, rotation_to_6d
from .config import ModelConfig

# name -> output channels of the part heads (Delta c, R_6D, s, revolute and prismatic current and
# max states, axis, Delta v, joint type incl. "not a part", category, shape feature, embedding)
HEADS = {"center": 3, "rot6d": 6, "size": 3, "rev_state": 1, "pris_state": 1, "rev_max": 1, "pris_max": 1,
         "axis": 3, "origin": 3, "joint": 4, "category": 10}
# name -> output channels of the refiner's residual heads: rotation and axis are multiplied by a
# predicted 6D rotation, the rest (ADDITIVE) added
RESIDUALS = {"center": 3, "rot6d": 6, "size": 3, "rev_state": 1, "pris_state": 1, "rev_max": 1, "pris_max": 1,
             "axis6d": 6, "origin": 3}
ADDITIVE = tuple(k for k in RESIDUALS if k not in ("rot6d", "axis6d"))


class FourierEmbedding(nn.Module):
    """xyz rescaled to [0, 1] by the cloud's extent, times 2 pi, through a fixed Gaussian
    projection; sin and cos (Tancik et al., as 3DETR)."""

    def __init__(self, dim: int, scale: float = 1.0):
        super().__init__()
        self.register_buffer("B", torch.randn(3, dim // 2) * scale)

    def forward(self, xyz, lo, hi):
        x = (xyz - lo[:, None]) / (hi - lo).clamp_min(1e-6)[:, None] * (2 * math.pi)
        x = x @ self.B
        return torch.cat([x.sin(), x.cos()], -1)


def head(dim: int, out: int, dropout: float) -> nn.Sequential:
    """3DETR's box MLP: Conv1d 256-256 with BatchNorm, ReLU and dropout, then a linear output."""
    return nn.Sequential(nn.Conv1d(dim, dim, 1, bias=False), nn.BatchNorm1d(dim), nn.ReLU(inplace=True),
                         nn.Dropout(dropout), nn.Conv1d(dim, dim, 1, bias=False), nn.BatchNorm1d(dim),
                         nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Conv1d(dim, out, 1))


class DecoderLayer(nn.Module):
    """Pre-norm: self-attention among queries, cross-attention to the encoder, feed-forward;
    positions are added to queries and keys in every layer."""

    def __init__(self, dim: int, heads: int, ffn: int, dropout: float, attention_dropout: float | None = None):
        super().__init__()
        attn_p = dropout if attention_dropout is None else min(attention_dropout, dropout)
        self.self_attn = nn.MultiheadAttention(dim, heads, dropout=attn_p, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, dropout=attn_p, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(dim, ffn), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ffn, dim))
        self.n1, self.n2, self.n3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.d1, self.d2, self.d3 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, tgt, memory, query_pos, memory_pos):
        h = self.n1(tgt)
        q = h + query_pos
        tgt = tgt + self.d1(self.self_attn(q, q, h, need_weights=False)[0])
        h = self.n2(tgt)
        tgt = tgt + self.d2(self.cross_attn(h + query_pos, memory + memory_pos, memory, need_weights=False)[0])
        return tgt + self.d3(self.ff(self.n3(tgt)))


class Decoder(nn.Module):
    def __init__(self, cfg: ModelConfig, layers: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(cfg.dec_dim, cfg.dec_heads, cfg.dec_ffn, dropout, cfg.attention_dropout)
                                    for _ in range(layers))
        self.norm = nn.LayerNorm(cfg.dec_dim)

    def forward(self, tgt, memory, query_pos, memory_pos) -> list[torch.Tensor]:
        out = []
        for layer in self.layers:
            tgt = layer(tgt, memory, query_pos, memory_pos)
            out.append(self.norm(tgt))
        return out


def decode_parts(raw: dict, query_xyz: torch.Tensor) -> dict:
    """Head outputs (B, Q, ...) -> part parameters: boxes, joint, class probabilities."""
    R = rotation_from_6d(raw["rot6d"])
    size = F.softplus(raw["size"]) + 1e-3
    center = query_xyz + raw["center"]
    out = {"center": center, "rotation": R, "size": size, "corners": corners(center, R, size),
           "axis": F.normalize(raw["axis"], dim=-1), "origin": query_xyz + raw["origin"],
           "type_logits": raw["joint"], "type_prob": raw["joint"].softmax(-1), "category_logits": raw["category"]}
    for k in ("rev_state", "pris_state", "rev_max", "pris_max"):
        out[k] = F.softplus(raw[k][..., 0])
    for k in ("shape", "embed"):
        if k in raw:
            out[k] = raw[k]
    return out


class PartHeads(nn.Module):
    def __init__(self, cfg: ModelConfig, dropout: float):
        super().__init__()
        sizes = dict(HEADS, shape=cfg.shape_dim, embed=cfg.embed_dim)
        self.heads = nn.ModuleDict({k: head(cfg.dec_dim, n, dropout) for k, n in sizes.items()})

    def forward(self, feat):  # (B, Q, D)
        x = feat.transpose(1, 2)
        return {k: h(x).transpose(1, 2) for k, h in self.heads.items()}


class Refiner(nn.Module):
    """N_R decoder layers on the decoder's last features plus an embedding of the predicted
    centre, then residual heads without dropout: rotation and axis are updated by a matrix
    product with a predicted 6D rotation, the rest by addition (before the output maps)."""

    def __init__(self, cfg: ModelConfig, embed: FourierEmbedding):
        super().__init__()
        self.embed = embed
        self.project = nn.Sequential(nn.Linear(cfg.dec_dim, cfg.dec_dim), nn.ReLU(inplace=True),
                                     nn.Linear(cfg.dec_dim, cfg.dec_dim))
        self.decoder = Decoder(cfg, cfg.refiner_layers, 0.0)
        self.heads = nn.ModuleDict({k: head(cfg.dec_dim, n, 0.0) for k, n in RESIDUALS.items()})
        for h in self.heads.values():  # start as the identity update
            nn.init.zeros_(h[-1].weight)
            nn.init.zeros_(h[-1].bias)

    def forward(self, feat, raw, query_xyz, memory, memory_pos, lo, hi):
        center = query_xyz + raw["center"]
        pos = self.project(self.embed(center.detach(), lo, hi))
        f = self.decoder(feat + pos, memory, pos, memory_pos)[-1]
        d = {k: h(f.transpose(1, 2)).transpose(1, 2) for k, h in self.heads.items()}
        eye6 = torch.tensor([1.0, 0, 0, 0, 1.0, 0], device=feat.device)
        dR = rotation_from_6d(d["rot6d"] + eye6)
        dA = rotation_from_6d(d["axis6d"] + eye6)
        R = dR @ rotation_from_6d(raw["rot6d"])
        axis = (dA @ F.normalize(raw["axis"], dim=-1)[..., None])[..., 0]
        refined = dict(raw)
        refined["rot6d"] = rotation_to_6d(R)
        refined["axis"] = axis
        for k in ADDITIVE:
            refined[k] = raw[k] + d[k]
        return refined
