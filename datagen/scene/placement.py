"""Place instances on the floor: yaw, position, gaps, and the room around them.

In: instances (object-frame geometry) and a random stream. Out: yaw and position for
each, so that every instance stands on the floor, the nearest other instance is
``gap[0]``-``gap[1]`` metres away, and no two footprints overlap -- footprints include
the space each part sweeps while opening to its current state, so instances do not
interpenetrate with their parts opened either.
"""
from __future__ import annotations

import numpy as np
from shapely import affinity
from shapely.geometry import MultiPoint, Polygon

from ..articulation.instance import InstanceSpec
from ..config import SceneConfig


class PlacementFailed(RuntimeError):
    pass


def footprint(inst: InstanceSpec) -> Polygon:
    """Convex hull of the instance's swept geometry projected on the floor (object frame, xz)."""
    pts = np.concatenate([p.sweep_points() for p in inst.parts])
    return MultiPoint(pts[:, [0, 2]]).convex_hull


def world_footprint(local: Polygon, yaw: float, position) -> Polygon:
    # world x = cos(yaw) x + sin(yaw) z ; world z = -sin(yaw) x + cos(yaw) z  (rotation about +y)
    c, s = np.cos(yaw), np.sin(yaw)
    g = affinity.affine_transform(local, [c, s, -s, c, 0.0, 0.0])
    return affinity.translate(g, position[0], position[2])


def place_instances(instances: list[InstanceSpec], rng: np.random.Generator, cfg: SceneConfig,
                    reach: list[InstanceSpec] | None = None) -> tuple[list[Polygon], int]:
    """Set yaw and position of every instance; return world footprints and rejection count.
    ``reach``: the instances as their footprints are to be taken (states.reach: the widest state
    of each part over a scene's joint states), default the instances themselves."""
    local = [footprint(i) for i in (reach or instances)]
    placed: list[Polygon] = []
    rejections = 0
    lo, hi = cfg.gap
    for k, inst in enumerate(instances):
        inst.yaw = float(rng.uniform(-np.radians(cfg.yaw_deg), np.radians(cfg.yaw_deg)))
        if k == 0:
            inst.position = [0.0, 0.0, 0.0]
            placed.append(world_footprint(local[0], inst.yaw, inst.position))
            continue
        for _ in range(cfg.placement_tries):
            anchor = placed[int(rng.integers(len(placed)))]
            gap = rng.uniform(lo, hi)
            ang = rng.uniform(0, 2 * np.pi)
            u = np.array([np.cos(ang), np.sin(ang)])
            shape0 = world_footprint(local[k], inst.yaw, [0, 0, 0])
            c_a = np.array(anchor.centroid.coords[0])
            reach = np.sqrt(anchor.minimum_rotated_rectangle.area) + np.sqrt(shape0.minimum_rotated_rectangle.area)
            t = reach + gap
            for _ in range(8):  # slide along u until the gap to the anchor is as drawn
                cand = affinity.translate(shape0, *(c_a + t * u))
                d = cand.distance(anchor)
                if abs(d - gap) < 1e-3:
                    break
                t -= d - gap if d > 0 else -0.1
            pos = c_a + t * u
            cand = affinity.translate(shape0, *pos)
            dists = [cand.distance(p) for p in placed]
            if min(dists) >= lo - 1e-6 and min(dists) <= hi + 1e-6:
                inst.position = [float(pos[0]), 0.0, float(pos[1])]
                placed.append(cand)
                break
            rejections += 1
        else:
            raise PlacementFailed(f"could not place instance {k + 1} of {len(instances)}")
    return placed, rejections


def scene_center(footprints: list[Polygon]) -> np.ndarray:
    xs = np.concatenate([np.asarray(f.exterior.coords)[:, 0] for f in footprints])
    zs = np.concatenate([np.asarray(f.exterior.coords)[:, 1] for f in footprints])
    return np.array([(xs.min() + xs.max()) / 2, 0.0, (zs.min() + zs.max()) / 2])


def room_bounds(footprints: list[Polygon], center: np.ndarray, camera_reach: float, rng: np.random.Generator,
                margin: tuple[float, float]) -> tuple[list[float], list[float]]:
    """A floor rectangle around the instances that also holds the camera region in front."""
    xs = np.concatenate([np.asarray(f.exterior.coords)[:, 0] for f in footprints])
    zs = np.concatenate([np.asarray(f.exterior.coords)[:, 1] for f in footprints])
    m = rng.uniform(*margin, size=4)
    x0 = min(xs.min() - m[0], center[0] - camera_reach - 0.3)
    x1 = max(xs.max() + m[1], center[0] + camera_reach + 0.3)
    z0 = zs.min() - m[2]
    z1 = max(zs.max() + m[3], center[2] + camera_reach + 0.3)
    return [float(x0), float(x1)], [float(z0), float(z1)]
