"""PointNet++ operations in plain PyTorch (no compiled CUDA ops): they run on a CPU and a GPU.

Shapes: ``xyz`` (B, N, 3), features (B, N, C); indices are long tensors into N.
"""
from __future__ import annotations

import torch


def furthest_point_sample(xyz: torch.Tensor, n: int, start: torch.Tensor | None = None) -> torch.Tensor:
    """(B, n) indices of a furthest point sampling of each cloud.

    Starts at index ``start`` (B,) (default 0, as 3DETR's CUDA kernel), then repeatedly adds
    the point farthest from those taken. Random starts give query oversampling its variety."""
    B, N, _ = xyz.shape
    n = min(n, N)
    idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), device=xyz.device, dtype=xyz.dtype)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device) if start is None else start.to(xyz.device).long()
    rows = torch.arange(B, device=xyz.device)
    for k in range(n):
        idx[:, k] = far
        d = ((xyz - xyz[rows, far][:, None, :]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        far = dist.argmax(-1)
    return idx


def gather(points: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """points (B, N, C) at idx (B, ...) -> (B, ..., C)."""
    B = points.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(points, 1, flat[..., None].expand(-1, -1, points.shape[-1]))
    return out.reshape(*idx.shape, points.shape[-1])


def ball_query(xyz: torch.Tensor, centers: torch.Tensor, radius: float, k: int, chunk: int = 256) -> torch.Tensor:
    """(B, M, k) indices of up to k points within ``radius`` of each centre.

    As PointNet++'s kernel: the first k in index order; a ball with fewer repeats its first
    point; an empty ball (impossible when the centres are points of the cloud) gets the nearest.
    Centres go in chunks so the distance matrix stays small."""
    if centers.shape[1] > chunk:
        return torch.cat([ball_query(xyz, c, radius, k, chunk) for c in centers.split(chunk, dim=1)], 1)
    d2 = torch.cdist(centers, xyz) ** 2  # (B, M, N)
    N = xyz.shape[1]
    inside = d2 <= radius * radius
    order = torch.arange(N, device=xyz.device).expand_as(d2)
    key = torch.where(inside, order, order + N)  # in-ball points first, in index order
    idx = key.topk(min(k, N), dim=-1, largest=False).indices
    idx = torch.gather(order, -1, idx)
    got = torch.gather(inside, -1, idx)
    first = torch.where(got[..., :1], idx[..., :1], d2.argmin(-1, keepdim=True))
    idx = torch.where(got, idx, first)
    if idx.shape[-1] < k:
        idx = torch.cat([idx, first.expand(*idx.shape[:-1], k - idx.shape[-1])], -1)
    return idx


def scatter_mean(values: torch.Tensor, index: torch.Tensor, size: int) -> torch.Tensor:
    """values (B, N, C), index (B, N) in [0, size) -> (B, size, C) mean of the values per index."""
    B, N, C = values.shape
    out = values.new_zeros(B, size, C)
    out.scatter_reduce_(1, index[..., None].expand(-1, -1, C), values, reduce="mean", include_self=False)
    return out


def scatter_max(values: torch.Tensor, index: torch.Tensor, size: int) -> torch.Tensor:
    """values (B, N, C), index (B, N) -> (B, size, C) max per index (0 where no value lands)."""
    B, N, C = values.shape
    out = values.new_zeros(B, size, C)
    out.scatter_reduce_(1, index[..., None].expand(-1, -1, C), values, reduce="amax", include_self=False)
    return out
