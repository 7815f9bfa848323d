"""The frames a split names and the pixels that are their foreground: what training, predict,
eval and view read of a dataset alike, through ``datagen.io`` only and without torch (so ``refmodel
eval`` and ``view`` start without it).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from datagen.io import Dataset, Frame, FrameError, FrameRef, is_dataset

from .config import RefConfig


class DataError(ValueError):
    """A dataset folder, split or frame cannot be used; the message names it."""


def open_split(root: str | Path, split: str, frames: int | None = None) -> tuple[Dataset, list[FrameRef]]:
    """A dataset folder and the frames of one of its splits or lists (``train``, ``val``, or a list
    file's path ending in .txt: a subset chosen elsewhere), the first ``frames``, or one line why not."""
    root = Path(root)
    if not is_dataset(root):
        raise DataError(f"{root}: not a dataset (dataset.json is missing)")
    try:
        ds = Dataset(root)
        refs = ds.from_list(split) if split.endswith(".txt") else ds.frames(split)
    except ValueError as e:  # datagen.io's: dataset.json or a frame list, named with what is wrong
        raise DataError(str(e)) from None
    except OSError as e:
        raise DataError(f"{e.filename or root}: cannot be read ({e.strerror or e})") from None
    missing = next((r for r in refs if not r.path.is_dir()), None)  # a frame list naming frames not there
    if missing:
        raise DataError(f"{split}: names {missing.split}/{missing.scene}/{missing.frame}, which {root} does not hold")
    refs = refs[:frames] if frames is not None else refs
    if not refs:
        raise DataError(f"{root}: split {split!r} has no frames")
    return ds, refs


def load_frame_as(ds: Dataset, ref: FrameRef, cfg: RefConfig) -> Frame:
    """A frame with the depth ``data.depth`` names in its ``depth`` (the sensor's, or the exact)."""
    try:
        frame = ds.load(ref)
        if cfg.data.depth == "sensor":
            frame.depth = frame.sensor_depth()
    except FrameError as e:
        raise DataError(str(e)) from None
    return frame


def object_mask(frame: Frame) -> np.ndarray:
    """The one foreground: every object pixel, ignored (occluded or truncated) instances included.
    The segmentation model is taught it, the detector trains on clouds lifted from it (noised), and
    ``gt`` at test time is it: the detector meets at test what it was trained on, whichever mask
    gives it. Parts of ignored instances are targets without a loss (criterion.py)."""
    return frame.instance > 0


def test_mask(frame: Frame, source: str, predicted: np.ndarray | None = None) -> np.ndarray:
    """The foreground a test cloud is lifted from: ``none`` every valid depth pixel, ``gt`` the
    segmentation model's target (``object_mask``: a perfect segmentation model, the upper bound of
    ``predicted``), ``predicted`` the segmentation model's mask."""
    if source == "none":
        return frame.depth > 0
    if source == "predicted":
        return predicted
    return object_mask(frame)
