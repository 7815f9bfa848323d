"""What each depth sensor is, and the config section that picks one (``sensor``).

Presets hold the peers' figures (shared/NOTES.md: D415 1280x720 at fx ~ 920 with 55 mm; D435
848x480 at fx ~ 430 with 50 mm). A frame's sensor (``Rig``) puts the left imager ``rgb_offset``
to the colour camera's left (-x, OpenCV camera frame), the right one ``baseline`` to the right of
the left one, and the projector between them; the three face where the colour camera faces.

The rendering and matching defaults of ``SensorConfig`` were chosen by measurement on the
fitness frames (docs/SENSOR.md): direct light only (no bounces) under a 1.5-pixel dot pattern at
40% fill gives SGBM 87% valid pixels at 0.2 px median disparity error; denoising smears the dots
(they are light, not albedo, so the denoiser's guides do not keep them). The projector and the
dimmed ambient light are rendered apart: in one render, Cycles picks one light a sample, and a
sample that picks the room's lamp leaves its pixel's dot out, so one render needed 4 samples; the
projector alone needs 1, and the ambient light, smooth, half the resolution. The
stage that uses them is ``datagen/sensor``; this module is data, at the bottom, so that the
config and scene.json can hold it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


@dataclass(frozen=True)
class Preset:
    name: str
    resolution: tuple[int, int]  # the imagers' native (width, height)
    fx: float  # pixels at the native resolution
    baseline: float  # metres between the imagers' centres
    rgb_offset: float  # metres from the left imager to the colour camera, along +x
    min_depth: float  # metres: nearer is out of the matcher's disparity range
    max_depth: float  # metres: farther is reported as no depth
    error_at_2m: float  # relative depth error at 2 m the datasheet gives (both: 2%), at the native resolution

    def inverse_depth_bound(self, width: int, slack: float = 1.5) -> float:
        """The median |1/z_sensor - 1/z| (1/m) validate allows: the datasheet's error at 2 m is
        a disparity error, so the same in inverse depth at every distance, and it grows as the
        imagers' width shrinks; ``slack`` 1.5 for SGBM's sub-pixel locking (docs/SENSOR.md)."""
        return slack * self.error_at_2m / 2.0 * self.resolution[0] / width


PRESETS = {
    # RealSense D415: rolling-shutter imagers with a narrow field, < 2% RMS error at 2 m (datasheet)
    "d415": Preset("d415", (1280, 720), 920.0, 0.055, 0.015, 0.3, 10.0, 0.02),
    # RealSense D435: global-shutter wide imagers, < 2% at 2 m (datasheet)
    "d435": Preset("d435", (848, 480), 430.0, 0.050, 0.015, 0.2, 10.0, 0.02),
}


@dataclass(frozen=True)
class Rig:
    """A frame's sensor: the imagers' intrinsics and where they sit in the colour camera's frame."""

    preset: Preset
    width: int
    height: int

    @property
    def fx(self) -> float:
        return self.preset.fx * self.width / self.preset.resolution[0]

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, (self.width - 1) / 2], [0.0, self.fx, (self.height - 1) / 2], [0.0, 0.0, 1.0]])

    def max_disparity(self) -> int:
        """Disparity levels that reach the preset's nearest depth, a multiple of 16 (StereoSGBM's)."""
        return int(math.ceil(self.fx * self.preset.baseline / self.preset.min_depth / 16.0)) * 16

    def imager_offset(self, side: str) -> np.ndarray:
        """The left or right imager's centre in the colour camera's frame (metres)."""
        x = -self.preset.rgb_offset + (self.preset.baseline if side == "right" else 0.0)
        return np.array([x, 0.0, 0.0])

    def projector_offset(self) -> np.ndarray:
        return self.imager_offset("left") + np.array([self.preset.baseline / 2, 0.0, 0.0])

    def world_from(self, world_from_camera: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """The pose of a device at ``offset`` in the colour camera's frame, facing as it faces."""
        T = np.eye(4)
        T[:3, 3] = offset
        return np.asarray(world_from_camera, float) @ T

    def spot_size(self) -> float:
        """The projector's cone (radians): the imagers' diagonal field of view."""
        half_w, half_h = self.width / 2 / self.fx, self.height / 2 / self.fx
        return 2 * math.atan(math.hypot(half_w, half_h))


def rig_for(preset: str, resolution: tuple[int, int] | None) -> Rig:
    p = PRESETS[preset]
    w, h = resolution or p.resolution
    return Rig(p, int(w), int(h))


class SensorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    kind: Literal["none", "stereo"] = Field("none", description=(
        "none: the exact depth only; stereo: every frame also gets depth_sensor.exr, active stereo as a RealSense"))
    preset: Literal["d415", "d435"] = Field("d435", description=(
        "the sensor (datagen/sensors.py); d435's 89 degree imagers cover the paper's 86.6 degree camera, "
        "d415's 70 degrees its middle only"))
    resolution: Optional[tuple[int, int]] = Field(None, description=(
        "the infrared views' [width, height]; unset: the preset's (D415 1280x720, D435 848x480), the field "
        "of view kept"))
    samples: int = Field(1, ge=1, le=65536, description="Cycles samples of an infrared view's projector pass")
    ambient_samples: int = Field(1, ge=1, le=65536, description="Cycles samples of an infrared view's ambient pass")
    ambient_scale: float = Field(0.5, gt=0.0, le=1.0, description=(
        "the ambient pass's resolution, a fraction of the imagers' (it is smooth: upsampled and added)"))
    denoise: bool = Field(False, description="denoise the infrared views (smears the projected dots)")
    bounces: int = Field(0, ge=0, le=128, description="light bounces in the infrared views (0: direct light only)")
    ambient: float = Field(0.1, ge=0.0, le=100.0, description="the scene's own lights in the infrared views, scaled")
    projector_power: float = Field(300.0, gt=0.0, le=1e6, description="the dot projector's watts")
    dot_size: float = Field(1.5, ge=0.5, le=32.0, description="infrared pixels a projected dot spans")
    dot_density: float = Field(0.4, gt=0.0, le=1.0, description="the fraction of the projector's pattern lit")
    noise: float = Field(1.0, ge=0.0, le=64.0, description="read noise of the 8-bit infrared images (grey levels)")
    block_size: int = Field(7, ge=3, le=21, description="StereoSGBM's block (odd)")
    uniqueness: int = Field(10, ge=0, le=100, description="StereoSGBM's uniqueness ratio (percent)")
    speckle_window: int = Field(100, ge=0, le=10000, description="islands of fewer pixels are removed (0: off)")
    lr_max_diff: int = Field(1, ge=-1, le=64, description="left-right consistency check, pixels (-1: off)")

    @model_validator(mode="after")
    def _matchable(self):
        if self.block_size % 2 == 0:
            raise ValueError(f"sensor.block_size must be odd, got {self.block_size}")
        rig = self.rig()
        levels = rig.max_disparity()
        if rig.width <= levels + self.block_size or rig.height <= self.block_size:
            raise ValueError(f"sensor.resolution {[rig.width, rig.height]}: the matcher needs a width above its "
                             f"{levels} disparity levels + the {self.block_size}-pixel block")
        return self

    @property
    def on(self) -> bool:
        return self.kind != "none"

    def rig(self):
        return rig_for(self.preset, self.resolution)
