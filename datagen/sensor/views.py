"""A frame's sensor views: the two imagers as cameras, the projector's pose, and the settings the
render stage lights them with (``InfraredSettings``), all from the config's sensor section."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..scene.spec import CameraSpec
from ..sensors import SensorConfig
from .stereo import MatchSettings, cv2_module, dot_pattern, sensor_depth

PATTERN_SEED = 0  # one physical projector: the same dots in every frame of every dataset
SEED_SPAN = 2**31 - 1  # Cycles' seed is a 32-bit int


@dataclass(frozen=True)
class InfraredSettings:
    """How the imagers see a scene (``BlenderSession(infrared=...)``)."""

    pattern: np.ndarray  # the projector's image, HxW in 0..1
    tan_half: tuple[float, float]  # tangents of the projector's half fields of view (x, y): the image's edges
    spot_size: float  # the lamp's cone, radians
    power: float  # the lamp's watts
    samples: int  # of the projector's pass
    denoise: bool
    bounces: int
    ambient: float  # the scene's own lights, scaled (0: no ambient pass)
    ambient_samples: int
    ambient_scale: float  # the ambient pass's resolution, a fraction of the imagers'


def infrared_settings(cfg: SensorConfig) -> InfraredSettings:
    rig = cfg.rig()
    w, h = max(1, round(rig.width / cfg.dot_size)), max(1, round(rig.height / cfg.dot_size))
    return InfraredSettings(pattern=dot_pattern(w, h, cfg.dot_density, PATTERN_SEED),
                            tan_half=(rig.width / 2 / rig.fx, rig.height / 2 / rig.fx), spot_size=rig.spot_size(),
                            power=cfg.projector_power, samples=cfg.samples, denoise=cfg.denoise, bounces=cfg.bounces,
                            ambient=cfg.ambient, ambient_samples=cfg.ambient_samples, ambient_scale=cfg.ambient_scale)


def imager_cameras(cfg: SensorConfig, cam: CameraSpec) -> tuple[list[CameraSpec], np.ndarray]:
    """The left and right imagers of the colour camera ``cam`` (own Cycles seeds: the same seed
    would put the same sampling noise at the same pixel of both, a false match at disparity 0),
    and the projector's world pose."""
    rig = cfg.rig()
    W = np.asarray(cam.world_from_camera, float)
    cams = [CameraSpec(f"{cam.id}-ir-{side}", rig.world_from(W, rig.imager_offset(side)).tolist(), rig.K.tolist(),
                       rig.width, rig.height, (int(cam.seed) + 1 + k) % SEED_SPAN)
            for k, side in enumerate(("left", "right"))]
    return cams, rig.world_from(W, rig.projector_offset())


def ambient_camera(cam: CameraSpec, scale: float) -> CameraSpec:
    """``cam`` at ``scale`` of its resolution, the same field of view: pixel edges kept, so that
    ``upsampled`` puts each of its pixels back where it was."""
    w, h = max(1, round(cam.width * scale)), max(1, round(cam.height * scale))
    sx, sy = w / cam.width, h / cam.height
    K = np.array(cam.K, float)
    K[0, 0], K[1, 1] = K[0, 0] * sx, K[1, 1] * sy
    K[0, 2], K[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
    return CameraSpec(f"{cam.id}-ambient", cam.world_from_camera, K.tolist(), w, h, cam.seed)


def upsampled(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A render of ``ambient_camera`` at the full camera's ``shape`` (H, W), bilinear."""
    cv2 = cv2_module()
    return cv2.resize(image, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def frame_sensor_depth(cfg: SensorConfig, cam: CameraSpec, left: np.ndarray, right: np.ndarray,
                       left_hit: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """The colour camera's depth_sensor.exr from its imagers' two linear renders (``left_hit``,
    ``hit``: where the left imager's and the colour camera's rays met a surface)."""
    settings = MatchSettings(block_size=cfg.block_size, uniqueness=cfg.uniqueness,
                             speckle_window=cfg.speckle_window, lr_max_diff=cfg.lr_max_diff)
    return sensor_depth(left, right, left_hit, hit, cfg.rig(), K_rgb=np.asarray(cam.K, float), settings=settings,
                        noise=cfg.noise, seed=int(cam.seed))
