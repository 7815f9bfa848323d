"""Ray casting against the posed scene (trimesh + embree), before any Cycles render.

``SceneGeometry`` holds the posed part meshes and the room as one labelled mesh. From a
camera it gives, per instance, the fraction of its own silhouette that is visible (not
occluded by others) inside the image, and the fraction of its silhouette -- taken on an
enlarged virtual image around the real one -- that the image border cuts off. The same
class renders exact per-pixel depth and part ids for the label checks.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..geometry import project
from ..io import box_corners
from ..mesh import ray_intersector


def in_image(u: np.ndarray, size: int) -> np.ndarray:
    """Pixel coordinates inside an image of ``size`` pixels: it spans [-0.5, size - 0.5)
    when integer coordinates are pixel centres (OpenCV)."""
    return (u >= -0.5) & (u < size - 0.5)


def camera_rays(K: np.ndarray, world_from_camera: np.ndarray, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
    """Unit world-frame directions through the pixel positions us x vs (row-major)."""
    U, V = np.meshgrid(us, vs)
    d = np.stack([(U - K[0, 2]) / K[0, 0], (V - K[1, 2]) / K[1, 1], np.ones_like(U)], -1).reshape(-1, 3)
    d = d @ world_from_camera[:3, :3].T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@dataclass
class Visibility:
    """How much of one instance a camera sees, decided before anything is rendered."""

    visible_fraction: float  # share of its in-image silhouette not occluded by others
    truncated_fraction: float  # share of its silhouette (enlarged image) outside the image
    pixels: int = 0  # visible pixels, full-resolution estimate
    silhouette_pixels: int = 0
    ignored: bool = False
    region: str = ""  # where the camera was sampled: hull or sector

    def to_json(self) -> dict:
        return {"visible_fraction": self.visible_fraction, "truncated_fraction": self.truncated_fraction,
                "pixels": self.pixels, "silhouette_pixels": self.silhouette_pixels, "ignored": self.ignored,
                "region": self.region}

    @classmethod
    def from_json(cls, d: dict) -> "Visibility":
        return cls(d["visible_fraction"], d["truncated_fraction"], d.get("pixels", 0), d.get("silhouette_pixels", 0),
                   d.get("ignored", False), d.get("region", ""))


@dataclass
class Labelled:
    mesh: trimesh.Trimesh  # world frame
    instance: int  # 0 = room
    part: int  # scene-wide part id, 0 = room


class SceneGeometry:
    def __init__(self, pieces: list[Labelled], boxes: dict[int, list] | None = None):
        meshes = [p.mesh for p in pieces]
        self.mesh = trimesh.util.concatenate(meshes)
        self.face_instance = np.concatenate([np.full(len(p.mesh.faces), p.instance) for p in pieces])
        self.face_part = np.concatenate([np.full(len(p.mesh.faces), p.part) for p in pieces])
        self.ray = ray_intersector(self.mesh)
        self.instance_ids = sorted({p.instance for p in pieces if p.instance > 0})
        self._alone = {}
        self._pieces = pieces
        self.boxes = boxes or {}

    def alone(self, instance: int):
        if instance not in self._alone:
            m = trimesh.util.concatenate([p.mesh for p in self._pieces if p.instance == instance])
            self._alone[instance] = ray_intersector(m)
        return self._alone[instance]

    # Exact renders for checks ------------------------------------------------
    def cast(self, world_from_camera: np.ndarray, K: np.ndarray, width: int, height: int, stride: float = 1.0):
        """Z-depth, instance id and part id at pixel centres (0 where nothing is hit)."""
        us = np.arange(int(np.ceil(width / stride))) * stride + (stride - 1) / 2  # block centres, OpenCV pixels
        vs = np.arange(int(np.ceil(height / stride))) * stride + (stride - 1) / 2
        R, t = world_from_camera[:3, :3], world_from_camera[:3, 3]
        dirs = camera_rays(K, world_from_camera, us, vs)
        origins = np.broadcast_to(t, dirs.shape).copy()
        tri, ray_idx, loc = self.ray.intersects_id(origins, dirs, multiple_hits=False, return_locations=True)
        depth = np.zeros(len(dirs))
        inst = np.zeros(len(dirs), dtype=np.int32)
        part = np.zeros(len(dirs), dtype=np.int32)
        depth[ray_idx] = (loc - t) @ R[:, 2]
        inst[ray_idx] = self.face_instance[tri]
        part[ray_idx] = self.face_part[tri]
        shape = (len(vs), len(us))
        return depth.reshape(shape), inst.reshape(shape), part.reshape(shape)

    # Visibility --------------------------------------------------------------
    def visibility(self, world_from_camera: np.ndarray, K: np.ndarray, width: int, height: int,
                   scale: float = 0.25, border: float = 1.0) -> dict[int, Visibility]:
        """Per instance: visible_fraction, truncated_fraction, pixels (full-resolution estimate)."""
        stride = 1.0 / scale
        t = world_from_camera[:3, 3]
        nu = int(np.ceil(width * (1 + 2 * border) / stride))
        nv = int(np.ceil(height * (1 + 2 * border) / stride))
        us = np.arange(nu) * stride + (stride - 1) / 2 - border * width  # block centres, OpenCV pixels
        vs = np.arange(nv) * stride + (stride - 1) / 2 - border * height
        in_u, in_v = in_image(us, width), in_image(vs, height)

        real = camera_rays(K, world_from_camera, us[in_u], vs[in_v])
        first = self.ray.intersects_first(np.broadcast_to(t, real.shape).copy(), real)
        hit_inst = np.where(first >= 0, self.face_instance[np.maximum(first, 0)], 0)
        out = {}
        for iid in self.instance_ids:
            iu, iv = self._window(iid, world_from_camera, K, us, vs)
            U, V = np.meshgrid(us[iu], vs[iv])
            inside = (in_image(U, width) & in_image(V, height)).reshape(-1)
            d = camera_rays(K, world_from_camera, us[iu], vs[iv])
            hits = self.alone(iid).intersects_any(np.broadcast_to(t, d.shape).copy(), d) if len(d) else np.zeros(0, bool)
            sil_all = int(hits.sum())
            sil_in = int((hits & inside).sum())
            vis = int((hit_inst == iid).sum())
            out[iid] = Visibility(vis / sil_in if sil_in else 0.0, 1.0 - sil_in / sil_all if sil_all else 1.0,
                                  int(round(vis * stride * stride)), int(round(sil_in * stride * stride)))
        return out

    def _window(self, iid, world_from_camera, K, us, vs):
        """Grid rows/columns that can see instance ``iid`` (its boxes' projection), as masks."""
        boxes = self.boxes.get(iid)
        full = (np.ones(len(us), bool), np.ones(len(vs), bool))
        if not boxes:
            return full
        corners = np.concatenate([box_corners(*b) for b in boxes])
        uv, front = project(K, (corners - world_from_camera[:3, 3]) @ world_from_camera[:3, :3])
        if not front.all():
            return full
        u, v = uv[:, 0], uv[:, 1]
        step_u = us[1] - us[0] if len(us) > 1 else 1.0
        step_v = vs[1] - vs[0] if len(vs) > 1 else 1.0
        return ((us >= u.min() - step_u) & (us <= u.max() + step_u), (vs >= v.min() - step_v) & (vs <= v.max() + step_v))


def is_ignored(v: Visibility, max_occlusion: float, max_truncation: float, min_pixels: int) -> bool:
    return (1.0 - v.visible_fraction) > max_occlusion or v.truncated_fraction > max_truncation or v.pixels < min_pixels
