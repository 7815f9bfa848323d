"""Image files of the contract: sRGB PNG, float32 depth EXR, uint8/uint16 index PNGs."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image


# The one channel name OpenCV 4.x, imageio's FreeImage and OpenEXR all read as the same
# float32 image; a channel named Z reads as zeros in the first two, with no error.
DEPTH_CHANNEL = "Y"


def linear_to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Blender's 'Standard' view transform: clip to [0, 1], sRGB OETF, round to 8 bits."""
    x = np.clip(rgb, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def write_png(path: str | Path, array: np.ndarray) -> None:
    path = Path(path)
    tmp = _tmp(path)
    if array.dtype == np.uint16:
        Image.fromarray(array.astype(np.uint16)).save(tmp, format="PNG")
    else:
        Image.fromarray(np.ascontiguousarray(array)).save(tmp, format="PNG")
    os.replace(tmp, path)


def read_png(path: str | Path) -> np.ndarray:
    with Image.open(path) as im:
        im.load()
        if im.mode in ("I;16", "I;16B", "I;16L"):
            return np.array(im, dtype=np.uint16)
        if im.mode == "I":
            return np.array(im).astype(np.uint16)
        return np.array(im)


def write_depth_exr(path: str | Path, depth: np.ndarray) -> None:
    import OpenEXR

    path = Path(path)
    tmp = _tmp(path)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {DEPTH_CHANNEL: np.ascontiguousarray(depth, dtype=np.float32)}) as f:
        f.write(str(tmp))
    os.replace(tmp, path)


def read_depth_exr(path: str | Path) -> np.ndarray:
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        name = next((c for c in (DEPTH_CHANNEL, "Z") if c in ch), None)  # datasets of format 1 wrote Z
        if name is None:
            raise ValueError(f"{path}: no depth channel '{DEPTH_CHANNEL}' (has {sorted(ch)})")
        return np.asarray(ch[name].pixels, dtype=np.float32)
