"""The paper's training augmentations, each drawing from the sample's own random stream.

- depth noise in the style of Dex-Net 2.0: a multiplicative Gamma(k, 1/k) factor per image
  and correlated Gaussian noise (i.i.d. on a grid ``gp_rescale`` times coarser than the
  image, upsampled bicubically), on pixels with depth only. The factor scales every lifted
  point about the camera centre (3.2% standard deviation: 13 cm at 4 m), so it is returned
  and the targets are scaled with it (data.py); the correlated noise (millimetres) is not;
- foreground-mask noise: border pixels displaced by a few pixels, then successive random
  dilations and erosions (as an inferred mask would be);
- colour as 3DETR (from VoteNet's SUN RGB-D code): per-channel brightness and shift,
  per-point jitter, 30% of the colours dropped;
- the cloud rotated about the floor normal within ±rotate_deg and scaled uniformly within
  ±scale (``rigid_scale`` returns the map so targets follow the points exactly).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation


def dexnet_depth_noise(depth: np.ndarray, rng: np.random.Generator, gamma_shape: float, sigma: float,
                       rescale: float) -> tuple[np.ndarray, float]:
    """The noised depth and its multiplicative factor (the map x -> factor x of the lifted cloud)."""
    valid = depth > 0
    factor = float(rng.gamma(gamma_shape, 1.0 / gamma_shape))
    out = depth * factor
    if sigma > 0:
        H, W = depth.shape
        gh, gw = max(2, int(np.ceil(H / rescale))), max(2, int(np.ceil(W / rescale)))
        grid = rng.normal(0.0, sigma, (gh, gw))
        field = ndimage.zoom(grid, (H / gh, W / gw), order=3)[:H, :W]
        out = out + field
    return np.where(valid, np.maximum(out, 1e-3), 0.0).astype(np.float32), factor


def noisy_mask(mask: np.ndarray, rng: np.random.Generator, shift: int = 3, fraction: float = 0.5,
               max_iterations: int = 2) -> np.ndarray:
    m = mask.copy()
    border = m ^ ndimage.binary_erosion(m)
    ys, xs = np.nonzero(border)
    pick = rng.random(len(ys)) < fraction
    ys, xs = ys[pick], xs[pick]
    dy, dx = rng.integers(-shift, shift + 1, (2, len(ys)))
    ty, tx = np.clip(ys + dy, 0, m.shape[0] - 1), np.clip(xs + dx, 0, m.shape[1] - 1)
    m[ty, tx] = mask[ys, xs]
    for _ in range(int(rng.integers(0, max_iterations + 1))):
        m = ndimage.binary_dilation(m)
    for _ in range(int(rng.integers(0, max_iterations + 1))):
        m = ndimage.binary_erosion(m)
    return m


def color_jitter(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """rgb (N, 3) in [0, 1]."""
    c = rgb * (1 + 0.4 * rng.random(3) - 0.2)
    c = c + (0.1 * rng.random(3) - 0.05)
    c = c + (0.05 * rng.random(len(c)) - 0.025)[:, None]
    c = np.clip(c, 0, 1)
    return c * (rng.random(len(c)) > 0.3)[:, None]


def rigid_scale(rng: np.random.Generator, up: np.ndarray, rotate_deg: float, scale: float) -> tuple[np.ndarray, float]:
    """A rotation about ``up`` within ±rotate_deg and a uniform factor within ±scale."""
    angle = np.radians(rng.uniform(-rotate_deg, rotate_deg))
    R = Rotation.from_rotvec(up / np.linalg.norm(up) * angle).as_matrix()
    return R, float(rng.uniform(1 - scale, 1 + scale))
