"""Motion between a frame and the same camera's frame at the next joint state (config states).

In: a frame's depth and part mask, its camera (K, world_from_camera), every part's world-frame
motion to the next state (``states.part_motions``: scene-wide part id -> 4x4), and the next
frame's depth and part mask. Out (``FrameFlow``): scene flow, the camera-frame displacement in
metres of the surface point each pixel sees to where that point is at the next state (0 on the
room and on parts that do not move); optical flow, that point's projection into the next frame
minus the pixel (OpenCV pixel centres); and a visibility mask, where that point is seen in the
next frame: inside it, with the same part id at the nearest pixel and the carried point's depth
within 2 mm + 0.05% of the next frame's there (``depth_at``: a thin panel's far side, a few
millimetres behind its near side, is hidden).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import backproject

VISIBLE_ABS, VISIBLE_REL = 0.002, 0.0005  # depth slack of the visibility test: 2 mm + 0.05% of the depth
FLOW_CHANNELS = ("X", "Y", "Z", "U", "V")  # flow.exr: scene flow (m, camera frame), optical flow (px)


@dataclass
class FrameFlow:
    scene: np.ndarray  # HxWx3 float32 metres, camera frame
    optical: np.ndarray  # HxWx2 float32 pixels (du, dv)
    visible: np.ndarray  # HxW bool

    def channels(self) -> dict[str, np.ndarray]:
        """flow.exr's channels (FLOW_CHANNELS)."""
        return dict(zip(FLOW_CHANNELS, [*np.moveaxis(self.scene, -1, 0), *np.moveaxis(self.optical, -1, 0)]))


def carried_points(depth: np.ndarray, part: np.ndarray, K: np.ndarray, world_from_camera: np.ndarray,
                   motions: dict[int, np.ndarray]) -> np.ndarray:
    """Each pixel's surface point (camera frame) and where its part's motion carries it, HxWx3
    each; pixels without depth stay at 0."""
    pts = backproject(depth, K).astype(np.float64)
    cam_from_world = np.linalg.inv(world_from_camera)
    moved = pts.copy()
    for pid, T in motions.items():
        m = (part == pid) & (depth > 0)
        if m.any():
            C = cam_from_world @ np.asarray(T) @ world_from_camera
            moved[m] = pts[m] @ C[:3, :3].T + C[:3, 3]
    return np.stack([pts, moved])


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (u, v) of camera-frame points, ...x2."""
    z = np.where(points[..., 2] > 1e-9, points[..., 2], np.inf)
    return np.stack([K[0, 0] * points[..., 0] / z + K[0, 2], K[1, 1] * points[..., 1] / z + K[1, 2]], -1)


@dataclass
class Interpolated:
    """A frame's depth at sub-pixel points: inverse depth bilinear between the four pixels around
    (``z``), where they are all of the point's part (``same``), and the four inverse depths' cross
    term relative to the first (``cross``: 0 on a plane, where 1/z is affine in (u, v))."""

    z: np.ndarray
    same: np.ndarray
    cross: np.ndarray


def interpolate_depth(depth: np.ndarray, part: np.ndarray, uv: np.ndarray, pid: np.ndarray) -> Interpolated:
    """``Interpolated`` at points (N x 2) of a frame; points within a pixel of the border use the
    border's four pixels."""
    H, W = depth.shape
    x0 = np.clip(np.floor(uv[:, 0]).astype(int), 0, W - 2)
    y0 = np.clip(np.floor(uv[:, 1]).astype(int), 0, H - 2)
    fx, fy = np.clip(uv[:, 0] - x0, 0, 1), np.clip(uv[:, 1] - y0, 0, 1)
    corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
    same = np.all([(part[r, c] == pid) & (depth[r, c] > 0) for r, c in corners], axis=0)
    inv = [1.0 / np.where(same, depth[r, c], 1.0) for r, c in corners]
    w = [(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]
    return Interpolated(1.0 / sum(wi * i for wi, i in zip(w, inv)), same,
                        np.abs(inv[0] - inv[1] - inv[2] + inv[3]) / inv[0])


def depth_at(depth: np.ndarray, part: np.ndarray, uv: np.ndarray, pid: np.ndarray) -> np.ndarray:
    """The depth at sub-pixel points (N x 2) of a frame: interpolated (``interpolate_depth``) where
    the four pixels around are all of part ``pid`` (exact on planes), else the nearest pixel's."""
    H, W = depth.shape
    at = interpolate_depth(depth, part, uv, pid)
    ui = np.clip(np.rint(uv[:, 0]).astype(int), 0, W - 1)
    vi = np.clip(np.rint(uv[:, 1]).astype(int), 0, H - 1)
    return np.where(at.same, at.z, depth[vi, ui])


def frame_flow(depth: np.ndarray, part: np.ndarray, K: np.ndarray, world_from_camera: np.ndarray,
               motions: dict[int, np.ndarray], depth_next: np.ndarray, part_next: np.ndarray) -> FrameFlow:
    """The flow of one frame into the same camera's frame at the next state (module docstring)."""
    K = np.asarray(K, dtype=np.float64)
    pts, moved = carried_points(depth, part, K, np.asarray(world_from_camera, dtype=np.float64), motions)
    valid = depth > 0
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W]
    uv = project(moved, K)
    optical = np.where(valid[..., None], uv - np.stack([u, v], -1), 0.0)
    ui, vi = np.rint(uv[..., 0]), np.rint(uv[..., 1])
    inside = valid & (moved[..., 2] > 0) & (ui >= 0) & (ui < W) & (vi >= 0) & (vi < H)
    ui, vi = np.where(inside, ui, 0).astype(int), np.where(inside, vi, 0).astype(int)
    z = moved[..., 2]
    visible = inside & (part_next[vi, ui] == part)
    at = depth_at(depth_next, part_next, uv[visible], part[visible])
    visible[visible] = np.abs(at - z[visible]) <= VISIBLE_ABS + VISIBLE_REL * z[visible]
    scene = np.where(valid[..., None], moved - pts, 0.0)
    return FrameFlow(scene.astype(np.float32), optical.astype(np.float32), visible)
