"""Light colours from correlated colour temperatures (colour-science)."""
from __future__ import annotations

import numpy as np


def cct_rgb(kelvin: float) -> np.ndarray:
    """Linear sRGB of a blackbody-like illuminant, normalised to luminance 1."""
    import colour

    xy = colour.temperature.CCT_to_xy_Kang2002(float(np.clip(kelvin, 1667, 25000)))
    rgb = colour.XYZ_to_RGB(colour.xy_to_XYZ(xy), "sRGB")
    rgb = np.maximum(rgb, 0.0)
    return rgb / (0.2126 * rgb[0] + 0.7152 * rgb[1] + 0.0722 * rgb[2])
