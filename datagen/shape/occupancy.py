"""Quadric decimation and occupancy samples of watertight part meshes.

Samples follow the paper (and Occupancy Networks' points.npz): half uniform in
[-0.5, 0.5]^3, a quarter on the surface offset along the normal by N(0, 0.1^2), a
quarter by N(0, 0.01^2). Inside/outside is a majority vote of ray-parity tests along
three fixed, non-axis-aligned directions, so a ray grazing an edge cannot flip a label.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import trimesh

from ..fileio import write_bytes
from ..io import occupancy_counts
from ..mesh import ray_intersector
from ..native import prefer_blender_libraries
from .watertight import ShapeError, is_closed_volume

DIRECTIONS = np.array([[0.5773, 0.5774, 0.5773], [-0.6247, 0.4851, 0.6120], [0.2673, -0.8018, 0.5345]])


def decimate(mesh: trimesh.Trimesh, faces: int, where: str = "part") -> trimesh.Trimesh:
    """Quadric edge collapse to about ``faces`` faces, keeping the mesh a closed volume."""
    prefer_blender_libraries()
    import pymeshlab

    if len(mesh.faces) <= faces:
        return mesh
    target = faces
    for _ in range(4):
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
        ms.meshing_decimation_quadric_edge_collapse(targetfacenum=int(target), preservetopology=True,
                                                    preservenormal=True, planarquadric=True, qualitythr=0.3)
        m = ms.current_mesh()
        out = trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)
        if out.volume < 0:
            out.invert()
        if is_closed_volume(out):
            return out
        target *= 2
        if target >= len(mesh.faces):
            break
    if is_closed_volume(mesh):
        return mesh
    raise ShapeError(f"{where}: decimation could not keep the mesh watertight")


def inside(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Majority vote of ray parity along three directions."""
    ray = ray_intersector(mesh)
    votes = np.zeros(len(points), dtype=np.int32)
    for d in DIRECTIONS:
        dirs = np.broadcast_to(d / np.linalg.norm(d), points.shape).copy()
        _, idx = ray.intersects_id(points, dirs, multiple_hits=True, return_locations=False)[:2]
        counts = np.bincount(idx, minlength=len(points))
        votes += (counts % 2).astype(np.int32)
    return votes >= 2


class OccupancySampler:
    """Fresh occupancy samples of one watertight part mesh (normalized part space)."""

    def __init__(self, mesh: trimesh.Trimesh, sigmas=(0.1, 0.01)):
        self.mesh = mesh
        self.sigmas = sigmas

    @staticmethod
    def counts(n: int) -> list[int]:
        """Points per kind (uniform, wide, narrow) of a sample of n, in the order they come."""
        return occupancy_counts(n)

    @classmethod
    def kinds(cls, n: int) -> np.ndarray:
        """The kind of each of n points: 0 uniform, 1 near the surface (first sigma), 2 (second)."""
        return np.repeat(np.arange(3, dtype=np.uint8), cls.counts(n))

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        n_u, *n_s = self.counts(n)
        pts = [rng.uniform(-0.5, 0.5, (n_u, 3))]
        for sigma, k in zip(self.sigmas, n_s):
            p, fidx = trimesh.sample.sample_surface(self.mesh, k, seed=int(rng.integers(2**31)))
            pts.append(p + self.mesh.face_normals[fidx] * rng.normal(0.0, sigma, (k, 1)))
        pts = np.concatenate(pts)
        return pts, inside(self.mesh, pts)


def write_occupancy(path: Path, points: np.ndarray, occ: np.ndarray, loc, scale, sigmas) -> None:
    """Occupancy Networks' points.npz keys (points float16, occupancies packed bits, loc and
    scale), plus which sampler made each point (``kind``: 0 uniform in the unit cube, 1 and
    2 near the surface with ``sigmas``) and the point ``count``. ``loc`` and ``scale`` map
    normalized part space to the asset's frame: x = loc + scale * x_n (per axis)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, points=points.astype(np.float16), occupancies=np.packbits(occ.astype(bool)),
                        count=np.int64(len(occ)), kind=OccupancySampler.kinds(len(occ)),
                        loc=np.asarray(loc, np.float32), scale=np.asarray(scale, np.float32),
                        sigmas=np.asarray(sigmas, np.float32))
    write_bytes(path, buf.getvalue())
