"""Do the targets stay with their points? The check every augmentation must pass.

A box label that misses its points teaches a detector nothing it can use on a clean test
cloud, so a sample is checked as a user would: each visible part's lifted points (the part of
their pixel, ``part.png``) tested against that part's own target box, grown on every side by
``slack`` of its diagonal (the correlated depth noise and the mask noise move points by
millimetres; a wrong scale moves them by tens of centimetres).

In: a ``FrameDataset`` (its config's augmentation, training or test), a number of epochs.
Out: ``Alignment``: every visible part's in-box fraction (parts with ``min_points`` points or
more), and the share of them with at least half their points in their box. ``refmodel train``
refuses a config whose share is under ``REQUIRED`` on its first frames.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

REQUIRED = 0.99  # share of visible parts with at least half their points inside their box
MIN_POINTS, SLACK = 30, 0.05


@dataclass
class Alignment:
    fractions: list[float] = field(default_factory=list)  # in-box fraction of each visible part

    @property
    def parts(self) -> int:
        return len(self.fractions)

    @property
    def share(self) -> float:
        """The share of visible parts with at least half their points in their own box (1 with none)."""
        return float(np.mean(np.asarray(self.fractions) >= 0.5)) if self.fractions else 1.0

    def __str__(self) -> str:
        median = float(np.median(self.fractions)) if self.fractions else float("nan")
        return (f"{100 * self.share:.1f}% of {self.parts} visible parts have at least half their points inside "
                f"their own box (median in-box fraction {median:.3f})")


def in_box_fractions(sample: dict, frame, min_points: int = MIN_POINTS, slack: float = SLACK) -> list[float]:
    """Each visible part's share of its sample points inside its own target box (grown by ``slack``
    of the diagonal); parts of ignored instances and parts with fewer than ``min_points`` are left out."""
    t, xyz = sample["targets"], sample["xyz"]
    ids = frame.part[sample["pixels"][:, 0], sample["pixels"][:, 1]]
    index = {p.id: j for j, p in enumerate(frame.parts)}
    out = []
    for pid in np.unique(ids):
        j = index.get(int(pid))
        pts = xyz[ids == pid]
        if j is None or t["ignore"][j] or len(pts) < min_points:
            continue
        half = t["size"][j] / 2 + slack * np.linalg.norm(t["size"][j])
        local = (pts - t["center"][j]) @ t["rotation"][j]
        out.append(float((np.abs(local) <= half).all(1).mean()))
    return out


def check(ds, epochs: int = 4, frames: int | None = None) -> Alignment:
    """The in-box fractions of ``ds``'s first ``frames`` samples over ``epochs`` epochs (its own
    augmentation: training or test). The dataset's epoch is put back after."""
    result, saved = Alignment(), ds.epoch
    try:
        for epoch in range(epochs):
            ds.epoch = epoch
            for i in range(min(frames or len(ds), len(ds))):
                result.fractions += in_box_fractions(ds[i], ds.load(ds.refs[i]))
    finally:
        ds.epoch = saved
    return result
