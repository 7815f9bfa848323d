"""Camera poses over the paper's sampling region.

Positions (on the floor plane) come from the union of the instances' floor footprints
and a circular sector centred on the scene centre spanning +-``sector_deg`` around the
front (+z); heights from ``height_range``; the camera looks at an instance (with jitter)
from above it, stays inside the room and at least ``min_distance`` from every instance.
"""
from __future__ import annotations

import numpy as np
from shapely.geometry import Point, Polygon

from ..config import CameraConfig
from ..geometry import axis_angle, intrinsics, look_at, rigid


def distance_to_box(point, center, rotation, size) -> float:
    """Euclidean distance from a point to a solid oriented box (0 inside)."""
    local = (np.asarray(point) - np.asarray(center)) @ np.asarray(rotation)
    d = np.maximum(np.abs(local) - np.asarray(size) / 2, 0.0)
    return float(np.linalg.norm(d))


def sample_in_polygon(poly: Polygon, rng: np.random.Generator, tries: int = 100) -> np.ndarray | None:
    x0, z0, x1, z1 = poly.bounds
    for _ in range(tries):
        p = rng.uniform([x0, z0], [x1, z1])
        if poly.contains(Point(p)):
            return p
    return None


def sample_floor_position(rng, cfg: CameraConfig, center, footprints) -> tuple[np.ndarray, str]:
    if footprints and rng.random() < cfg.hull_probability:
        p = sample_in_polygon(footprints[int(rng.integers(len(footprints)))], rng)
        if p is not None:
            return p, "hull"
    phi = rng.uniform(-np.radians(cfg.sector_deg), np.radians(cfg.sector_deg))
    r = np.sqrt(rng.uniform(cfg.distance[0] ** 2, cfg.distance[1] ** 2))
    return np.array([center[0] + r * np.sin(phi), center[2] + r * np.cos(phi)]), "sector"


def sample_camera(rng: np.random.Generator, cfg: CameraConfig, center, footprints, boxes, room) -> tuple[np.ndarray | None, str]:
    """One candidate world_from_camera (OpenCV), or None with the reason it was refused.

    ``boxes``: per instance, a list of current part boxes (center, rotation, size) in world.
    ``room``: (x-range, z-range).
    """
    xz, region = sample_floor_position(rng, cfg, center, footprints)
    eye = np.array([xz[0], rng.uniform(*cfg.height_range), xz[1]])
    (rx0, rx1), (rz0, rz1) = room
    if not (rx0 + 0.15 < eye[0] < rx1 - 0.15 and rz0 + 0.15 < eye[2] < rz1 - 0.15):
        return None, "outside_room"
    inst = int(rng.integers(len(boxes)))
    centers = np.array([b[0] for b in boxes[inst]])
    sizes = np.array([b[2] for b in boxes[inst]])
    lo = (centers - sizes / 2).min(0)
    hi = (centers + sizes / 2).max(0)
    target = (lo + hi) / 2 + rng.normal(0.0, cfg.target_jitter, 3)
    if eye[1] <= target[1] + 0.05:
        return None, "below_target"
    for parts in boxes:
        if min(distance_to_box(eye, *b) for b in parts) < cfg.min_distance:
            return None, "too_close"
    T = look_at(eye, target)
    roll = rng.uniform(-np.radians(cfg.roll_deg), np.radians(cfg.roll_deg))
    T = T @ rigid(axis_angle([0, 0, 1.0], roll))
    return T, region


def camera_intrinsics(cfg: CameraConfig) -> np.ndarray:
    return intrinsics(cfg.width, cfg.height, cfg.hfov_deg)
