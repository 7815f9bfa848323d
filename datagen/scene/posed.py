"""Posed geometry of a scene: where every mesh, part box and wall is, in the world frame.

The one source of placed geometry for the render, the ray caster (visibility and label
checks), the frame labels and the debug drawings, so they cannot drift apart.

A visual mesh lands in the world by ``world_from_mesh = object_matrix @ mesh_matrix``:

- ``object_matrix`` = instance pose · joint motion · diag(scale) · flip. A rigid motion
  times a diagonal matrix, so a renderer's location / rotation / scale holds it exactly.
- ``mesh_matrix`` = the mesh's placement in the model's own frame (rigid, or with a URDF
  mesh scale). It carries any rotation of the mesh relative to the model's axes, so it
  must be applied to the mesh data itself: composed with an anisotropic scale it would
  make a shear, which an object transform (Blender's included) cannot store.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from ..articulation.instance import InstanceSpec, PartSpec
from ..assets.model import load_mesh
from .spec import RoomSpec


@dataclass
class PlacedMesh:
    part: int  # the part's index in its instance
    mesh: str  # mesh file
    object_matrix: np.ndarray  # 4x4, rigid times diagonal: world_from_model-frame-scaled
    mesh_matrix: np.ndarray  # 4x4, model frame from mesh file

    @property
    def world_from_mesh(self) -> np.ndarray:
        return self.object_matrix @ self.mesh_matrix


def part_motion_world(inst: InstanceSpec, part: PartSpec) -> np.ndarray:
    """world_from_object of the part at its current state (rigid)."""
    return inst.world_from_object() @ part.motion()


def placed_meshes(inst: InstanceSpec, parts: list[PartSpec] | None = None) -> list[PlacedMesh]:
    """Every visual mesh of the instance (or of ``parts``) at the current state."""
    L = inst.linear()
    L_inv = np.linalg.inv(L)
    out = []
    for p in inst.parts if parts is None else parts:
        A = part_motion_world(inst, p) @ L
        out += [PlacedMesh(p.index, v.mesh, A, L_inv @ np.asarray(v.object_from_mesh, np.float64))
                for v in p.visuals]
    return out


def part_box_world(inst: InstanceSpec, part: PartSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The part's current box (center, rotation, size) in the world frame."""
    T = part_motion_world(inst, part)
    return T[:3, :3] @ np.asarray(part.box_center) + T[:3, 3], T[:3, :3], np.asarray(part.box_size)


def instance_boxes(inst: InstanceSpec) -> list:
    return [part_box_world(inst, p) for p in inst.parts]


def part_mesh_world(inst: InstanceSpec, part: PartSpec) -> trimesh.Trimesh:
    ms = [load_mesh(pm.mesh).copy().apply_transform(pm.world_from_mesh) for pm in placed_meshes(inst, [part])]
    return trimesh.util.concatenate(ms) if len(ms) > 1 else ms[0]


# The floor's top lies this far below y = 0, where instances stand: a model surface at y = 0
# facing up (the floor of an open tub) would otherwise be coplanar with the floor, and the
# render and the ray cast could each pick a different one of the two (found on 11700).
FLOOR_DROP = 1e-3


def room_mesh(room: RoomSpec, thickness: float = 0.05) -> trimesh.Trimesh:
    """Floor slab (the first 12 faces) and four walls, world frame."""
    (x0, x1), (z0, z1), h = room.x, room.z, room.height
    t = thickness

    def bx(lo, hi):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        return trimesh.creation.box(extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2))

    return trimesh.util.concatenate([
        bx((x0 - t, -t - FLOOR_DROP, z0 - t), (x1 + t, -FLOOR_DROP, z1 + t)),
        bx((x0 - t, 0, z0 - t), (x0, h, z1 + t)),
        bx((x1, 0, z0 - t), (x1 + t, h, z1 + t)),
        bx((x0, 0, z0 - t), (x1, h, z0)),
        bx((x0, 0, z1), (x1, h, z1 + t)),
    ])
