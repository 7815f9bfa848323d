"""From two infrared renders to the depth the colour camera's pixels get.

``infrared_8bit`` makes the imagers' 8-bit images (one exposure for the pair, as the sensor's
auto-exposure sets both, and read noise); ``match`` runs OpenCV's StereoSGBM with its
left-right consistency check; ``disparity_to_depth`` is z = fx b / d in the left imager's frame;
``align`` re-projects that depth into the colour camera (RealSense's aligned depth: each depth
pixel's footprint splatted, the nearest surface kept).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import ConfigError
from ..sensors import Rig


class SensorUnavailable(ConfigError):
    """OpenCV (opencv-python-headless) is not installed and the config asks for stereo depth."""


def cv2_module():
    try:
        import cv2
    except ImportError:
        raise SensorUnavailable("config error: sensor.kind = \"stereo\": needs OpenCV "
                                "(pip install opencv-python-headless)") from None
    return cv2


@dataclass(frozen=True)
class MatchSettings:
    """StereoSGBM's settings (the config's sensor section)."""

    block_size: int = 7
    uniqueness: int = 10  # percent: the best match must beat the second by this much
    speckle_window: int = 100  # pixels: smaller islands of disparity are removed (RealSense filters similarly)
    speckle_range: int = 2  # disparity levels within an island
    lr_max_diff: int = 1  # pixels: the left-right consistency check


def dot_pattern(width: int, height: int, density: float, seed: int = 0) -> np.ndarray:
    """The projector's image: a fixed pseudo-random field of one-pixel dots (HxW float32, 0/1)."""
    rng = np.random.default_rng(seed)
    return (rng.random((height, width)) < density).astype(np.float32)


def infrared_8bit(left: np.ndarray, right: np.ndarray, noise: float, seed: int,
                  percentile: float = 99.0) -> tuple[np.ndarray, np.ndarray]:
    """Linear renders (HxW) as the imagers' 8-bit images: the left view's ``percentile`` exposed at
    220 of 255 for both, Gaussian read noise of ``noise`` levels (seeded: the same frame, the same
    images)."""
    ref = float(np.percentile(left, percentile))
    gain = 220.0 / ref if ref > 0 else 1.0
    rng = np.random.default_rng(seed)
    out = []
    for img in (left, right):
        v = img.astype(np.float64) * gain
        if noise > 0:
            v = v + rng.normal(0.0, noise, v.shape)
        out.append(np.clip(np.rint(v), 0, 255).astype(np.uint8))
    return out[0], out[1]


def match(left: np.ndarray, right: np.ndarray, levels: int, settings: MatchSettings) -> np.ndarray:
    """Disparity of each left pixel (float32, pixels; 0 where the matcher gives none)."""
    cv2 = cv2_module()
    b = settings.block_size
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=levels, blockSize=b, P1=8 * b * b, P2=32 * b * b,
                                 disp12MaxDiff=settings.lr_max_diff, uniquenessRatio=settings.uniqueness,
                                 speckleWindowSize=settings.speckle_window, speckleRange=settings.speckle_range,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d = sgbm.compute(left, right).astype(np.float32) / 16.0
    return np.where(d > 0, d, 0.0).astype(np.float32)


def disparity_to_depth(disparity: np.ndarray, rig: Rig) -> np.ndarray:
    """z-depth in the left imager's frame; 0 where there is no disparity or it is out of range."""
    with np.errstate(divide="ignore"):
        z = np.where(disparity > 0, rig.fx * rig.preset.baseline / np.maximum(disparity, 1e-6), 0.0)
    ok = (z >= rig.preset.min_depth) & (z <= rig.preset.max_depth)
    return np.where(ok, z, 0.0).astype(np.float32)


def align(depth_ir: np.ndarray, K_ir: np.ndarray, K_rgb: np.ndarray, rgb_from_ir: np.ndarray,
          shape: tuple[int, int]) -> np.ndarray:
    """``depth_ir`` (left imager) as z-depth of the colour camera's pixels (``shape`` H, W): each
    depth pixel's square lifted at its depth, moved by ``rgb_from_ir`` (4x4), projected, and
    every colour pixel whose centre it covers gets its z; where several do, the nearest."""
    H, W = shape
    v, u = np.nonzero(depth_ir > 0)
    z = depth_ir[v, u].astype(np.float64)
    corners = []
    for du, dv in ((-0.5, -0.5), (0.5, 0.5)):
        rays = np.stack([u + du, v + dv, np.ones_like(u, float)], 1) @ np.linalg.inv(K_ir).T
        p = rays * z[:, None] @ rgb_from_ir[:3, :3].T + rgb_from_ir[:3, 3]
        q = p @ np.asarray(K_rgb, float).T
        corners.append((q[:, 0] / q[:, 2], q[:, 1] / q[:, 2], p[:, 2]))
    (x0, y0, z0), (x1, y1, z1) = corners
    zt = (z0 + z1) / 2
    c0 = np.ceil(np.minimum(x0, x1) - 1e-9).astype(int), np.ceil(np.minimum(y0, y1) - 1e-9).astype(int)
    c1 = np.floor(np.maximum(x0, x1)).astype(int), np.floor(np.maximum(y0, y1)).astype(int)
    out = np.full(H * W, np.inf)
    span = int(min(4, max(1, (c1[0] - c0[0]).max(initial=0) + 1, (c1[1] - c0[1]).max(initial=0) + 1)))
    for dy in range(span):
        for dx in range(span):
            x, y = c0[0] + dx, c0[1] + dy
            ok = (x <= c1[0]) & (y <= c1[1]) & (x >= 0) & (x < W) & (y >= 0) & (y < H) & (zt > 0)
            np.minimum.at(out, y[ok] * W + x[ok], zt[ok])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(H, W).astype(np.float32)


def sensor_depth(left: np.ndarray, right: np.ndarray, left_hit: np.ndarray, hit: np.ndarray, rig: Rig, *,
                 K_rgb: np.ndarray, settings: MatchSettings, noise: float, seed: int) -> np.ndarray:
    """The colour camera's sensor depth (the shape of ``hit``) from the two linear infrared renders
    (HxW each). None where a ray met no surface: the left imager's (``left_hit`` False: nothing
    returns the projector's light, whatever the matcher makes of the background) or the colour
    camera's (``hit`` False: nothing is there to measure, though the re-projected footprint of a
    depth pixel beside it may reach that pixel)."""
    l8, r8 = infrared_8bit(left, right, noise, seed)
    depth_ir = np.where(left_hit, disparity_to_depth(match(l8, r8, rig.max_disparity(), settings), rig), 0.0)
    T = np.eye(4)
    T[:3, 3] = rig.imager_offset("left")  # colour camera from left imager: the imager's centre in the colour frame
    return np.where(hit, align(depth_ir, rig.K, K_rgb, T, hit.shape), 0.0).astype(np.float32)
