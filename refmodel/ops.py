"""PointNet++ operations in plain PyTorch (no compiled CUDA ops): they run on a CPU and a GPU.

Shapes: ``xyz`` (B, N, 3), features (B, N, C); indices are long tensors into N.
"""
from __future__ import annotations

import torch
from torch.profiler import record_function


def furthest_point_sample(xyz: torch.Tensor, n: int, start: torch.Tensor | None = None) -> torch.Tensor:
    """(B, n) indices of a furthest point sampling of each cloud.

    Starts at index ``start`` (B,) (default 0, as 3DETR's CUDA kernel), then repeatedly adds
    the point farthest from those taken. Random starts give query oversampling its variety.
    One small step per point taken, so the loop works in place on a (B, 3, N) copy (3x faster
    on a CPU than fresh tensors each step; ``furthest_point_sample_plain`` is the same, plainly)."""
    with record_function("fps"):
        B, N, _ = xyz.shape
        n = min(n, N)
        pts = xyz.detach().transpose(1, 2).contiguous()
        idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
        dist = torch.full((B, N), float("inf"), device=xyz.device, dtype=xyz.dtype)
        far = torch.zeros(B, dtype=torch.long, device=xyz.device) if start is None else start.to(xyz.device).long()
        rows = torch.arange(B, device=xyz.device)
        diff, d = torch.empty_like(pts), torch.empty_like(dist)
        for k in range(n):
            idx[:, k] = far
            torch.sub(pts, pts[rows, :, far].unsqueeze(-1), out=diff)
            torch.sum(diff.square_(), 1, out=d)
            torch.minimum(dist, d, out=dist)
            far = dist.argmax(-1)
        return idx


def furthest_point_sample_plain(xyz: torch.Tensor, n: int, start: torch.Tensor | None = None) -> torch.Tensor:
    """``furthest_point_sample`` written plainly (the reference its fast loop is tested against)."""
    B, N, _ = xyz.shape
    n = min(n, N)
    idx = torch.zeros(B, n, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), device=xyz.device, dtype=xyz.dtype)
    far = torch.zeros(B, dtype=torch.long, device=xyz.device) if start is None else start.to(xyz.device).long()
    rows = torch.arange(B, device=xyz.device)
    for k in range(n):
        idx[:, k] = far
        dist = torch.minimum(dist, ((xyz - xyz[rows, far][:, None, :]) ** 2).sum(-1))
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
    with record_function("ball query"):
        return torch.cat([_ball(xyz, c, radius, k) for c in centers.split(chunk, dim=1)], 1)


def _ball(xyz: torch.Tensor, centers: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """One chunk of centres: the in-ball points counted in index order (a cumulative sum), the
    j-th found by binary search where the count reaches j (1.7x faster than a top-k over N)."""
    d2 = torch.cdist(centers, xyz).square_()  # (B, M, N)
    N = xyz.shape[1]
    count = (d2 <= radius * radius).cumsum(-1, dtype=torch.int32)
    want = torch.arange(1, k + 1, device=xyz.device, dtype=torch.int32).expand(*count.shape[:-1], k).contiguous()
    idx = torch.searchsorted(count, want)  # N where the ball holds fewer than j points
    got = idx < N
    first = torch.where(got[..., :1], idx[..., :1], d2.argmin(-1, keepdim=True))
    return torch.where(got, idx, first)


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
