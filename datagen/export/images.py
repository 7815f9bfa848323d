"""Colour encoding of the rendered image: linear scene-referred RGB to 8-bit sRGB."""
from __future__ import annotations

import numpy as np


def linear_to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Blender's 'Standard' view transform: clip to [0, 1], sRGB OETF, round to 8 bits."""
    x = np.clip(rgb, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)
