"""The paper's foreground segmentation model: DeepLabV3+ with a ResNeXt50-32x4d encoder on RGB + depth.

The paper uses the off-the-shelf ``segmentation-models-pytorch`` (smp) DeepLabV3Plus. That
package needs torchvision, whose PyPI wheels are CUDA builds that do not import beside the CPU
build of torch this project pins, so this file builds the same network in plain PyTorch, as
smp's defaults have it (read from its source): a ResNet-family encoder whose last stage is
dilated (output stride 16), an ASPP head of a 1x1 branch, three depthwise-separable atrous
branches (rates 12, 24, 36) and image pooling, projected to 256 channels with dropout 0.5; a
separable 3x3 conv, bilinear upsampling by 4, the stride-4 features reduced to 48 channels by
a 1x1 conv and concatenated, a separable 3x3 conv, then a 1x1 conv to one logit and bilinear
upsampling by 4. The first convolution takes 4 channels. Weights start random: nothing is
downloaded (smp would load ImageNet weights; the paper does not say whether it did).

In: ``rgbd`` (B, 4, H, W): RGB normalized with ImageNet's mean and std, then depth / depth_max.
Out: foreground logits (B, 1, H, W). H and W need not be multiples of 16 (padded inside).
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .config import SegmentConfig

RGB_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
RGB_STD = np.array([0.229, 0.224, 0.225], np.float32)
# encoder: block kind, blocks per stage, groups, width per group
ENCODERS = {"resnext50_32x4d": ("bottleneck", (3, 4, 6, 3), 32, 4), "resnet18": ("basic", (2, 2, 2, 2), 1, 64)}


def conv_bn_relu(cin: int, cout: int, k: int = 1, stride: int = 1, dilation: int = 1, groups: int = 1) -> list:
    pad = dilation * (k - 1) // 2
    return [nn.Conv2d(cin, cout, k, stride, pad, dilation, groups, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True)]


class Block(nn.Module):
    """A ResNet block: basic (two 3x3) or bottleneck (1x1, grouped 3x3, 1x1 to 4x), with a
    projected shortcut where the shape changes."""

    def __init__(self, kind: str, cin: int, planes: int, stride: int, dilation: int, groups: int, base_width: int):
        super().__init__()
        if kind == "basic":
            cout, mid = planes, planes
            layers = conv_bn_relu(cin, mid, 3, stride, dilation) + [
                nn.Conv2d(mid, cout, 3, 1, dilation, dilation, bias=False), nn.BatchNorm2d(cout)]
        else:
            cout, mid = planes * 4, int(planes * base_width / 64) * groups
            layers = conv_bn_relu(cin, mid) + conv_bn_relu(mid, mid, 3, stride, dilation, groups) + [
                nn.Conv2d(mid, cout, 1, bias=False), nn.BatchNorm2d(cout)]
        self.body = nn.Sequential(*layers)
        self.short = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
                      if stride != 1 or cin != cout else nn.Identity())
        self.out_channels = cout

    def forward(self, x):
        return F.relu(self.body(x) + self.short(x))


class Encoder(nn.Module):
    """ResNet/ResNeXt with a 4-channel stem; the last stage dilated instead of strided (output
    stride 16). Returns the stride-4 and stride-16 features."""

    def __init__(self, cfg: SegmentConfig, in_channels: int = 4):
        super().__init__()
        kind, blocks, groups, per_group = ENCODERS[cfg.encoder]
        w = cfg.width
        base_width = per_group * w // 64 if kind == "bottleneck" else w
        self.stem = nn.Sequential(*conv_bn_relu(in_channels, w, 7, 2), nn.MaxPool2d(3, 2, 1))
        stages, cin = [], w
        for k, n in enumerate(blocks):
            planes, stride, dilation = w * 2 ** k, (1 if k in (0, 3) else 2), (2 if k == 3 else 1)
            layer = []
            for b in range(n):
                blk = Block(kind, cin, planes, stride if b == 0 else 1, dilation, groups, base_width)
                layer.append(blk)
                cin = blk.out_channels
            stages.append(nn.Sequential(*layer))
        self.stages = nn.ModuleList(stages)
        self.channels = (stages[0][-1].out_channels, cin)

    def forward(self, x):
        x = self.stem(x)
        low = self.stages[0](x)
        x = low
        for stage in self.stages[1:]:
            x = stage(x)
        return low, x


def separable(cin: int, cout: int, dilation: int = 1) -> list:
    """Depthwise 3x3 then pointwise 1x1, then BN and ReLU (smp's SeparableConv2d blocks)."""
    return [nn.Conv2d(cin, cin, 3, 1, dilation, dilation, groups=cin, bias=False), nn.Conv2d(cin, cout, 1, bias=False),
            nn.BatchNorm2d(cout), nn.ReLU(True)]


class ASPP(nn.Module):
    def __init__(self, cin: int, cout: int, rates, dropout: float):
        super().__init__()
        self.branches = nn.ModuleList([nn.Sequential(*conv_bn_relu(cin, cout))]
                                      + [nn.Sequential(*separable(cin, cout, r)) for r in rates])
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), *conv_bn_relu(cin, cout))
        self.project = nn.Sequential(*conv_bn_relu(5 * cout, cout), nn.Dropout(dropout))

    def forward(self, x):
        pooled = F.interpolate(self.pool(x), size=x.shape[-2:], mode="bilinear", align_corners=False)
        return self.project(torch.cat([b(x) for b in self.branches] + [pooled], 1))


class DeepLabV3Plus(nn.Module):
    def __init__(self, cfg: SegmentConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        low_c, high_c = self.encoder.channels
        d = cfg.decoder_channels
        self.aspp = nn.Sequential(ASPP(high_c, d, cfg.atrous_rates, cfg.aspp_dropout), *separable(d, d))
        self.low = nn.Sequential(*conv_bn_relu(low_c, cfg.highres_channels))
        self.fuse = nn.Sequential(*separable(d + cfg.highres_channels, d))
        self.head = nn.Conv2d(d, 1, 1)

    def forward(self, rgbd: torch.Tensor) -> torch.Tensor:
        H, W = rgbd.shape[-2:]
        x = F.pad(rgbd, (0, -W % 16, 0, -H % 16))
        low, high = self.encoder(x)
        up = F.interpolate(self.aspp(high), size=low.shape[-2:], mode="bilinear", align_corners=True)
        y = self.head(self.fuse(torch.cat([up, self.low(low)], 1)))
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=True)[..., :H, :W]


def network_input(rgb: np.ndarray, depth: np.ndarray, cfg: SegmentConfig) -> np.ndarray:
    """(H, W, 3) uint8 and (H, W) metres -> (4, h, w) float32 at ``image_scale``."""
    x = np.concatenate([(rgb.astype(np.float32) / 255 - RGB_MEAN) / RGB_STD,
                        np.clip(depth / cfg.depth_max, 0, 1)[..., None].astype(np.float32)], -1)
    t = torch.from_numpy(x).permute(2, 0, 1)
    if cfg.image_scale < 1:
        h, w = (max(16, round(n * cfg.image_scale)) for n in depth.shape)
        t = F.interpolate(t[None], size=(h, w), mode="area")[0]
    return t.numpy()


@torch.no_grad()
def predict_mask(model: DeepLabV3Plus, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """A frame's foreground (H, W) bool: logits at ``image_scale``, bilinearly back to full size."""
    cfg = model.cfg
    dev = next(model.parameters()).device
    x = torch.from_numpy(network_input(rgb, depth, cfg))[None].to(dev)
    logits = F.interpolate(model(x), size=depth.shape, mode="bilinear", align_corners=False)[0, 0]
    return (torch.sigmoid(logits) > cfg.threshold).cpu().numpy() & (depth > 0)


class SegmentStep(nn.Module):
    """The training loss: binary cross-entropy over pixels plus a soft Dice loss per frame, each
    a sum divided by the step's counts (``counts``: pixels, frames), as the detector's terms."""

    def __init__(self, model: DeepLabV3Plus):
        super().__init__()
        self.model = model

    @staticmethod
    def counts(batch: dict) -> torch.Tensor:
        t = batch["target"]
        return torch.tensor([float(t.numel()), float(t.shape[0])])

    def forward(self, batch: dict, norm: torch.Tensor):
        logits = self.model(batch["image"]).float()
        target = batch["target"]
        bce = F.binary_cross_entropy_with_logits(logits, target, reduction="sum") / norm[0].clamp_min(1)
        p = torch.sigmoid(logits)
        inter, total = (p * target).sum((1, 2, 3)), (p + target).sum((1, 2, 3))
        dice = (1 - (2 * inter + 1) / (total + 1)).sum() / norm[1].clamp_min(1)
        loss = bce + dice
        return loss, {"bce": float(bce.detach()), "dice": float(dice.detach()), "total": float(loss.detach())}
