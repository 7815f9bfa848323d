"""Boxes and rotations in torch: 6D rotations (RoMa), box corners, points in boxes.

A box is (centre c, rotation R, size s) as in the dataset's frame.json: corners are
c + R diag(s) (±0.5, ±0.5, ±0.5), on the corner table of the dataset contract
(``datagen.io.BOX_CORNER_SIGNS``): ``corners`` is ``datagen.io.box_corners`` in torch.
RoMa is imported where it is used: it imports torch._dynamo, a second of every ``refmodel``
start (eval and ``predict --oracle`` use no rotation of it).
"""
from __future__ import annotations

import torch

from datagen.io import BOX_CORNER_SIGNS

SIGNS = torch.as_tensor(BOX_CORNER_SIGNS, dtype=torch.float32)


def rotation_from_6d(x: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) proper rotations (Zhou et al.: Gram-Schmidt of two columns)."""
    import roma

    return roma.special_gramschmidt(x.reshape(*x.shape[:-1], 2, 3).transpose(-1, -2))


def rotation_to_6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns, the inverse of ``rotation_from_6d``."""
    return R[..., :, :2].transpose(-1, -2).reshape(*R.shape[:-2], 6)


def corners(center: torch.Tensor, rotation: torch.Tensor, size: torch.Tensor) -> torch.Tensor:
    """(..., 3), (..., 3, 3), (..., 3) -> (..., 8, 3)."""
    local = SIGNS.to(center) * size[..., None, :]
    return center[..., None, :] + local @ rotation.transpose(-1, -2)


def to_box_frame(points: torch.Tensor, center, rotation, size) -> torch.Tensor:
    """Normalized box space of points: (R diag(s))^-1 (p - c); the box is [-0.5, 0.5]^3.

    points (..., N, 3) with one box (..., 3) / (..., 3, 3) / (..., 3) per leading index."""
    return ((points - center[..., None, :]) @ rotation) / size[..., None, :]


def from_box_frame(points: torch.Tensor, center, rotation, size) -> torch.Tensor:
    return (points * size[..., None, :]) @ rotation.transpose(-1, -2) + center[..., None, :]


def rotate_about(points: torch.Tensor, axis: torch.Tensor, angle: torch.Tensor, origin: torch.Tensor) -> torch.Tensor:
    """Points (..., N, 3) rotated by ``angle`` (...) about the line (origin, axis) (..., 3)."""
    import roma

    R = roma.rotvec_to_rotmat(torch.nn.functional.normalize(axis, dim=-1) * angle[..., None])
    return (points - origin[..., None, :]) @ R.transpose(-1, -2) + origin[..., None, :]
