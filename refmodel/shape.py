"""The part shape decoder: ConvONet's tri-plane encoder on the xy and yz planes, and the
paper's implicit decoder (4 fully connected layers with leaky ReLU) with the part's shape
feature h concatenated to the sampled local feature.

Everything is in normalized part space (the part's box is [-0.5, 0.5]^3): in are the input
points of a part (P, M, 3) with a validity mask, the query points (P, T, 3) and h (P, D_h);
out are occupancy logits (P, T).
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .config import ModelConfig
from .ops import scatter_max, scatter_mean

PLANES = ("xy", "yz")  # the paper uses only these two of ConvONet's three
AXES = {"xy": (0, 1), "yz": (1, 2), "xz": (0, 2)}


def plane_coords(p: torch.Tensor, plane: str, padding: float) -> torch.Tensor:
    """ConvONet's normalize_coordinate: p / (1 + padding) + 0.5, clipped into [0, 1)."""
    a, b = AXES[plane]
    uv = p[..., [a, b]] / (1 + padding) + 0.5
    return uv.clamp(0.0, 1 - 1e-5)


def cell_index(uv: torch.Tensor, reso: int) -> torch.Tensor:
    ij = (uv * reso).long()
    return ij[..., 0] + reso * ij[..., 1]


class ResnetBlockFC(nn.Module):
    def __init__(self, size_in: int, size_out: int | None = None):
        super().__init__()
        size_out = size_out or size_in
        self.fc0, self.fc1 = nn.Linear(size_in, size_out), nn.Linear(size_out, size_out)
        self.shortcut = nn.Linear(size_in, size_out, bias=False) if size_in != size_out else None
        nn.init.zeros_(self.fc1.weight)

    def forward(self, x):
        dx = self.fc1(F.relu(self.fc0(F.relu(x))))
        return (self.shortcut(x) if self.shortcut is not None else x) + dx


class UNet(nn.Module):
    """A small 2D U-Net (widths f, 2f, 4f for depth 3), the same for every plane."""

    def __init__(self, channels: int, filters: int, depth: int):
        super().__init__()
        widths = [filters * 2 ** k for k in range(depth)]
        self.down = nn.ModuleList()
        c = channels
        for w in widths:
            self.down.append(nn.Sequential(nn.Conv2d(c, w, 3, padding=1), nn.ReLU(inplace=True),
                                           nn.Conv2d(w, w, 3, padding=1), nn.ReLU(inplace=True)))
            c = w
        self.up = nn.ModuleList()
        self.upconv = nn.ModuleList()
        for w in reversed(widths[:-1]):
            self.upconv.append(nn.ConvTranspose2d(c, w, 2, stride=2))
            self.up.append(nn.Sequential(nn.Conv2d(2 * w, w, 3, padding=1), nn.ReLU(inplace=True),
                                         nn.Conv2d(w, w, 3, padding=1), nn.ReLU(inplace=True)))
            c = w
        self.out = nn.Conv2d(c, channels, 1)

    def forward(self, x):
        skips = []
        for k, block in enumerate(self.down):
            x = block(x)
            if k < len(self.down) - 1:
                skips.append(x)
                x = F.max_pool2d(x, 2)
        for upconv, block in zip(self.upconv, self.up):
            x = upconv(x)
            x = block(torch.cat([x, skips.pop()], 1))
        return self.out(x)


class ShapeDecoder(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        h = cfg.point_hidden
        self.cfg = cfg
        self.fc_pos = nn.Linear(3, 2 * h)
        self.blocks = nn.ModuleList(ResnetBlockFC(2 * h, h) for _ in range(cfg.point_blocks))
        self.fc_c = nn.Linear(h, cfg.c_dim)
        self.unet = UNet(cfg.c_dim, cfg.unet_filters, cfg.unet_depth)
        widths = [cfg.c_dim + cfg.shape_dim] + [cfg.decoder_hidden] * cfg.decoder_layers
        self.fcs = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.fc_out = nn.Linear(cfg.decoder_hidden, 1)

    def _pool(self, net, index, valid):
        """Max-pool point features into their plane cells and gather them back, summed over planes."""
        reso = self.cfg.plane_resolution
        out = 0
        for plane in PLANES:
            pooled = scatter_max(net.masked_fill(~valid[..., None], -1e4), index[plane], reso * reso)
            out = out + torch.gather(pooled, 1, index[plane][..., None].expand(-1, -1, net.shape[-1]))
        return out

    def encode(self, points: torch.Tensor, valid: torch.Tensor) -> dict[str, torch.Tensor]:
        """Plane features (P, C, reso, reso) of each part's input points (P, M, 3)."""
        reso, pad = self.cfg.plane_resolution, self.cfg.plane_padding
        index = {pl: cell_index(plane_coords(points, pl, pad), reso) for pl in PLANES}
        net = self.blocks[0](self.fc_pos(points))
        for block in self.blocks[1:]:
            net = block(torch.cat([net, self._pool(net, index, valid)], -1))
        c = self.fc_c(net) * valid[..., None]
        planes = {}
        for pl in PLANES:
            # padding points go to one extra cell, dropped after
            feat = scatter_mean(c, index[pl].masked_fill(~valid, reso * reso), reso * reso + 1)[:, : reso * reso]
            feat = feat.transpose(1, 2).reshape(points.shape[0], -1, reso, reso)
            planes[pl] = self.unet(feat)
        return planes

    def decode(self, planes: dict, query: torch.Tensor, shape_feature: torch.Tensor) -> torch.Tensor:
        pad = self.cfg.plane_padding
        feat = 0
        for pl, grid in planes.items():
            uv = plane_coords(query, pl, pad) * 2 - 1  # grid_sample wants [-1, 1]; x indexes width
            feat = feat + F.grid_sample(grid, uv[:, :, None, :], mode="bilinear", padding_mode="border",
                                        align_corners=True)[..., 0].transpose(1, 2)
        x = torch.cat([feat, shape_feature[:, None, :].expand(-1, query.shape[1], -1)], -1)
        for fc in self.fcs:
            x = F.leaky_relu(fc(x), 0.2)
        return self.fc_out(x)[..., 0]

    def forward(self, points, valid, query, shape_feature):
        return self.decode(self.encode(points, valid), query, shape_feature)
