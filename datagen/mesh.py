"""Plain functions on trimesh meshes that several stages need: ray casting, UV mapping."""
from __future__ import annotations

import numpy as np
import trimesh


def ray_intersector(mesh: trimesh.Trimesh):
    """Embree ray queries when embreex is installed (float32, fast), else trimesh's own."""
    if trimesh.ray.has_embree:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh, scale_to_box=False)
    from trimesh.ray.ray_triangle import RayMeshIntersector

    return RayMeshIntersector(mesh)


def uv_mapped(mesh: trimesh.Trimesh, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-face planar UVs (box mapping by the dominant normal axis), metres -> UV units.

    Returns unshared vertices (3 per face), their UVs and faces."""
    tri = mesh.vertices[mesh.faces]
    normals = mesh.face_normals
    dom = np.argmax(np.abs(normals), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[dom]
    uv = np.take_along_axis(tri, keep[:, None, :].repeat(3, 1), axis=2) / scale
    v = tri.reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    return v, uv.reshape(-1, 2), f
