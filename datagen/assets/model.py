"""An articulated model as the rest of the pipeline sees it: parts, joints, meshes.

All geometry is in the canonical object frame of SPEC.md (x right, y up, z front,
bottom on y = 0, centred in x and z) at the closed state (every joint state 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import trimesh

from ..geometry import transform_points


class AssetError(ValueError):
    """A model cannot be used; the message names the model, the file and the problem."""


@dataclass
class Visual:
    mesh: str  # absolute path of an OBJ file
    object_from_mesh: np.ndarray  # 4x4 at the closed state
    link: str

    def to_json(self) -> dict:
        return {"mesh": self.mesh, "object_from_mesh": np.round(self.object_from_mesh, 9).tolist(), "link": self.link}


@dataclass
class ModelJoint:
    """A part's joint in the object frame; positive state opens, 0 is closed."""

    type: str  # fixed | revolute | prismatic
    axis: np.ndarray
    origin: np.ndarray
    urdf_name: str = ""
    q_closed: float = 0.0  # URDF joint value at the closed state
    sign: float = 1.0  # state = sign * (q - q_closed)
    range: float = 0.0  # opening range allowed by the URDF limits

    def to_json(self) -> dict:
        return {
            "type": self.type,
            "axis": np.round(self.axis, 12).tolist(),
            "origin": np.round(self.origin, 12).tolist(),
            "urdf_name": self.urdf_name,
            "q_closed": self.q_closed,
            "sign": self.sign,
            "range": self.range,
        }


@dataclass
class ModelPart:
    index: int  # 0 is the base part
    name: str
    links: list[str]
    joint: ModelJoint
    visuals: list[Visual] = field(default_factory=list)

    def bounds(self) -> np.ndarray:
        pts = np.concatenate(
            [transform_points(v.object_from_mesh, load_mesh(v.mesh).vertices) for v in self.visuals]
        )
        return np.stack([pts.min(0), pts.max(0)])


@dataclass
class ArticulatedModel:
    model_id: str
    category: str
    source: str  # partnet | procedural
    path: str
    parts: list[ModelPart]
    frozen: list[dict] = field(default_factory=list)  # joints folded into a parent part, and why
    partnet_category: str = ""
    checksum: str = ""
    yaw_deg: float = 0.0  # turn about +y applied at loading (alignment), degrees

    @property
    def articulated(self) -> list[ModelPart]:
        return [p for p in self.parts if p.joint.type != "fixed"]

    def bounds(self) -> np.ndarray:
        b = np.stack([p.bounds() for p in self.parts])
        return np.stack([b[:, 0].min(0), b[:, 1].max(0)])


@lru_cache(maxsize=512)
def load_mesh(path: str) -> trimesh.Trimesh:
    """Geometry of one mesh file (materials are the renderer's business)."""
    p = Path(path)
    if not p.exists():
        raise AssetError(f"{p}: mesh file is missing")
    try:
        m = trimesh.load(str(p), force="mesh", process=False, skip_materials=True)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise AssetError(f"{p}: mesh file is unreadable ({e.__class__.__name__}: {e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise AssetError(f"{p}: mesh file has no faces")
    if not np.all(np.isfinite(m.vertices)):
        raise AssetError(f"{p}: mesh file has non-finite vertices")
    return trimesh.Trimesh(vertices=np.asarray(m.vertices, np.float64), faces=np.asarray(m.faces), process=False)


def mesh_points(pieces, max_points: int) -> np.ndarray:
    """The vertices of meshes ``(path, 4x4 map)`` under their maps, each mesh's evenly
    subsampled to at most ``max_points``: what bounds, sweeps and fronts are measured on."""
    pts = []
    for path, T in pieces:
        v = load_mesh(path).vertices
        if len(v) > max_points:
            v = v[np.linspace(0, len(v) - 1, max_points).astype(int)]
        pts.append(transform_points(T, v))
    return np.concatenate(pts) if pts else np.zeros((0, 3))


@lru_cache(maxsize=256)
def load_pieces(path: str) -> tuple[trimesh.Trimesh, ...]:
    """A mesh file split into its objects ('o' groups), each as plain geometry."""
    whole = load_mesh(path)
    try:
        scene = trimesh.load(str(path), split_object=True, group_material=False, process=False, skip_materials=True)
    except Exception:
        return (whole,)
    if not isinstance(scene, trimesh.Scene) or len(scene.geometry) < 2:
        return (whole,)
    return tuple(trimesh.Trimesh(np.asarray(g.vertices, np.float64), np.asarray(g.faces), process=False)
                 for g in scene.geometry.values() if len(g.faces))
