"""The paper's detector: masked encoder, decoder with Fourier query embeddings and part heads,
refiner, and the part shape decoder.

In: a batch of camera-frame point clouds (B, N, 3) with colour features (B, N, 3). Out
(``forward``): per decoder layer, the decoded parts of every query (``decoder.decode_parts``);
the refined parts of the last layer; the query positions. ``part_points`` gives the shape
decoder its input: each part's points in its own normalized box.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.profiler import record_function

from .boxes import to_box_frame
from .config import ModelConfig
from .decoder import Decoder, FourierEmbedding, PartHeads, Refiner, decode_parts
from .encoder import MaskedEncoder
from .ops import furthest_point_sample, gather
from .shape import ShapeDecoder


class PartDetector(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.dec_dim
        self.encoder = MaskedEncoder(cfg, cfg.in_features)
        self.embed = FourierEmbedding(d, cfg.fourier_scale)
        self.query_proj = nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, d))
        self.decoder = Decoder(cfg, cfg.dec_layers, cfg.dec_dropout)
        self.heads = PartHeads(cfg, cfg.mlp_dropout)
        self.refiner = Refiner(cfg, self.embed) if cfg.refiner_layers else None
        self.shape = ShapeDecoder(cfg)

    def encode(self, xyz: torch.Tensor, features: torch.Tensor) -> dict:
        lo, hi = xyz.min(1).values, xyz.max(1).values
        enc_xyz, enc_feat = self.encoder(xyz, features)
        return {"xyz": enc_xyz, "features": enc_feat, "pos": self.embed(enc_xyz, lo, hi), "lo": lo, "hi": hi}

    def decode(self, enc: dict, queries: int, start: torch.Tensor | None = None, refine_all: bool = False,
               last_only: bool = False) -> dict:
        """Parts of ``queries`` queries placed by FPS over the encoder's points (from ``start``).

        ``layers[k]`` holds the decoder layer's ``parts`` and, for the last layer (every layer
        with ``refine_all``, as in training), the refiner's ``refined`` parts; ``parts`` of the
        output is what inference uses: the last layer, refined. ``last_only`` (inference) runs the
        heads of the last layer alone: the others' serve the auxiliary losses of training."""
        q_idx, q_xyz, feats = self.query_features(enc, queries, start)
        layers = []
        for k, f in enumerate(feats):
            if last_only and k < len(feats) - 1:
                continue
            with record_function("heads"):
                raw = self.heads(f)
                layer = {"parts": decode_parts(raw, q_xyz)}
            if self.refiner is not None and (refine_all or k == len(feats) - 1):
                with record_function("refiner"):
                    refined = self.refiner(f, raw, q_xyz, enc["features"], enc["pos"], enc["lo"], enc["hi"])
                    layer["refined"] = decode_parts(refined, q_xyz)
            layers.append(layer)
        last = layers[-1]
        return {"query_xyz": q_xyz, "layers": layers, "parts": last.get("refined", last["parts"])}

    def query_features(self, enc: dict, queries: int, start: torch.Tensor | None = None):
        """The queries (their indices into the encoder's points and their xyz) and every decoder
        layer's features of them (after the shared norm): what the part heads read."""
        q_idx = furthest_point_sample(enc["xyz"], queries, start)
        q_xyz = gather(enc["xyz"], q_idx)
        q_pos = self.query_proj(self.embed(q_xyz, enc["lo"], enc["hi"]))
        with record_function("decoder layers"):
            # zeros: 3DETR's; the encoder's feature at the query's point tells queries apart from the first step
            tgt = gather(enc["features"], q_idx) if self.cfg.query_init == "encoder" else torch.zeros_like(q_pos)
            return q_idx, q_xyz, self.decoder(tgt, enc["features"], q_pos, enc["pos"])

    def forward(self, xyz, features, queries: int | None = None, start=None, refine_all: bool = False) -> dict:
        return self.decode(self.encode(xyz, features), queries or self.cfg.queries, start, refine_all)

    def part_points(self, xyz: torch.Tensor, batch: torch.Tensor, center, rotation, size, count: int,
                    generator: torch.Generator | None = None):
        """Each part's input points: the cloud's points inside its box, in normalized box space,
        ``count`` of them at random (with a validity mask where the box holds fewer)."""
        local = to_box_frame(xyz[batch], center, rotation, size)  # (P, N, 3)
        inside = local.abs().amax(-1) <= 0.5
        key = torch.rand(inside.shape, device=xyz.device, generator=generator) + (~inside).float() * 2
        idx = key.topk(min(count, key.shape[1]), dim=1, largest=False).indices
        pts = torch.gather(local, 1, idx[..., None].expand(-1, -1, 3))
        return pts, torch.gather(inside, 1, idx)


def parameter_counts(model: PartDetector) -> dict[str, int]:
    return {name: sum(p.numel() for p in m.parameters()) for name, m in model.named_children()} | {
        "total": sum(p.numel() for p in model.parameters())}
