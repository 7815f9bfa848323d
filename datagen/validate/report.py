"""What ``datagen validate`` found: the problems, each frame's deep-check figures, and the summary
a run prints."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .maps import NormalAgreement


@dataclass(frozen=True)
class Problem:
    """A failed check: where (a file or folder) and what; frame checks also name the frame (its
    folder's name), the check, the value measured and the limit it broke, so callers never
    parse the text."""

    where: str
    message: str
    frame: str | None = None
    check: str | None = None
    value: float | None = None
    limit: float | None = None

    def __str__(self) -> str:
        return f"{self.where}: {self.message}"


@dataclass(frozen=True)
class FrameCheck:
    """One frame's deep-check figures."""

    frame: str  # split/scene/frame
    depth_median_mm: float
    part_agreement: float
    in_box_min: float | None  # the least share of a part's pixels inside its box (None: no part checked)
    normals: NormalAgreement | None = None  # depth-map normals against normal.exr (None: the frame has none)


@dataclass
class Report:
    frames: int = 0
    scenes: int = 0
    assets: int = 0
    errors: list[Problem] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    deep: list[FrameCheck] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors

    def fail(self, where, msg: str, **detail) -> None:
        self.errors.append(Problem(str(where), msg, **detail))

    def summary(self) -> str:
        lines = [f"checked {self.scenes} scenes, {self.frames} frames, {self.assets} assets"]
        d = self.deep
        if d:
            boxes = [c.in_box_min for c in d if c.in_box_min is not None]
            lines.append(f"deep checks on {len(d)} frames: depth median error max "
                         f"{max(c.depth_median_mm for c in d):.4f} mm, part-id agreement min "
                         f"{min(c.part_agreement for c in d) * 100:.2f}%, pixels inside their box min "
                         f"{min(boxes) * 100 if boxes else 100:.2f}%")
            normals = [c.normals for c in d if c.normals is not None]
            if normals:
                from .maps import NORMAL_OFF_DEG

                off, pixels = sum(n.off for n in normals), sum(n.pixels for n in normals)
                lines.append(f"depth-map normals over {NORMAL_OFF_DEG:.0f} deg off normal.exr: {off / max(pixels, 1):.2%} "
                             f"of {pixels} pixels on {len(normals)} frames (edges and creases; informational)")
        lines += [f"warning: {w}" for w in self.warnings[:20]]
        if len(self.warnings) > 20:
            lines.append(f"warning: ... and {len(self.warnings) - 20} more")
        lines.append("OK" if self.ok else f"FAILED: {len(self.errors)} problems")
        lines += [f"  {e}" for e in self.errors[:50]]
        if len(self.errors) > 50:
            lines.append(f"  ... and {len(self.errors) - 50} more")
        return "\n".join(lines)
