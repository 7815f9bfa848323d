"""SAPIEN's URDF loader in a PhysX-only scene: the kinematic tree and link poses of a model.

No render device is needed: visual and collision elements are stripped from the URDF
before SAPIEN reads it (the meshes are read by trimesh elsewhere), so SAPIEN only builds
the articulation, its joint types, limits and forward kinematics.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..fileio import private_tmp
from ..geometry import quat_wxyz_to_matrix, rigid
from .model import AssetError


def sapien_articulation(urdf: Path):
    """A PhysX-only articulation of the URDF (visual and collision shapes left out)."""
    from ..native import prefer_blender_libraries

    prefer_blender_libraries()
    import sapien

    root = ET.parse(urdf).getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
    loader = scene.create_urdf_loader()
    with private_tmp("urdf") as tmp:
        stripped = Path(tmp) / "kinematics.urdf"  # no meshes left, so its folder does not matter
        stripped.write_text(ET.tostring(root, encoding="unicode"))
        try:
            builders, actors, _ = loader.parse(str(stripped))
            if len(builders) != 1 or actors:
                raise AssetError(f"{urdf}: URDF must describe exactly one articulated object")
            art = builders[0].build()
        except AssetError:
            raise
        except Exception as e:
            raise AssetError(f"{urdf}: SAPIEN cannot build the articulation ({e})") from None
    return scene, art


class Kinematics:
    """SAPIEN forward kinematics of one model: base_from_link for a joint configuration."""

    def __init__(self, urdf: Path):
        self.scene, self.art = sapien_articulation(urdf)
        self.joints = {j.child_link.name: j for j in self.art.get_active_joints()}
        self.order = [j.name for j in self.art.get_active_joints()]
        self.links = {l.name: l for l in self.art.get_links()}

    def set(self, q_by_link: dict[str, float]) -> None:
        q = np.zeros(self.art.dof)
        for i, j in enumerate(self.art.get_active_joints()):
            q[i] = q_by_link.get(j.child_link.name, 0.0)
        self.art.set_qpos(q)

    def link_pose(self, name: str) -> np.ndarray:
        p = self.links[name].entity_pose
        return rigid(quat_wxyz_to_matrix(p.q), p.p)

    def joint_frame(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """Point on and direction of the joint axis (base frame); SAPIEN joints move along x."""
        p = self.joints[link].get_global_pose()
        return np.asarray(p.p, np.float64), quat_wxyz_to_matrix(p.q)[:, 0]

    def limits(self, link: str) -> tuple[float, float]:
        lim = np.asarray(self.joints[link].get_limit(), dtype=np.float64).reshape(-1)
        return float(lim[0]), float(lim[1])


