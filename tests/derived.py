"""Fixtures derived from the shared real models by editing their files, as real CAD can be."""
from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


def _floats(text: str) -> np.ndarray:
    return np.array([float(x) for x in text.split()])


def modelled_open(src: Path, dst: Path, link: str, angle: float) -> Path:
    """Copy a model with ``link``'s meshes rotated open by ``angle`` about its revolute hinge.

    The joint's limits move by ``-angle`` so that the closed pose stays reachable and the
    range now straddles 0: the URDF's rest pose (q = 0) is open, as in many real models,
    so the loader's closed-state placement carries a rotation that is not axis-aligned.
    Assumes the link's visuals and joint carry no rpy (true of the fixtures used).
    """
    shutil.copytree(src, dst)
    urdf = (dst / "mobility.urdf").read_text()
    j = re.search(r'<joint name="[^"]+" type="revolute">(?:(?!</joint>).)*?<child link="%s"/>.*?</joint>' % link, urdf, re.S)
    assert j, f"{link} has no revolute joint"
    block = j.group(0)
    assert "rpy" not in block
    axis = _floats(re.search(r'<axis xyz="([^"]+)"', block).group(1))
    lo, hi = (float(x) for x in re.search(r'<limit lower="([^"]+)" upper="([^"]+)"', block).groups())
    assert hi - lo > angle > 0
    new_block = re.sub(r'<limit lower="[^"]+" upper="[^"]+"', f'<limit lower="{lo - angle!r}" upper="{hi - angle!r}"', block)
    urdf = urdf.replace(block, new_block)
    lk = re.search(r'<link name="%s">.*?</link>' % link, urdf, re.S).group(0)
    assert "rpy" not in lk
    # The hinge passes through the link frame's origin; in a mesh's frame that is -(visual origin).
    R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    done = set()
    for xyz, mesh in re.findall(r'<origin xyz="([^"]+)"/>\s*<geometry>\s*<mesh filename="([^"]+)"/>', lk):
        if mesh in done:
            continue
        done.add(mesh)
        pivot = -_floats(xyz)
        f = dst / mesh
        lines = []
        for line in f.read_text().splitlines():
            if line.startswith("v "):
                v = _floats(line[2:])[:3]
                x, y, z = R @ (v - pivot) + pivot
                line = f"v {x:.9f} {y:.9f} {z:.9f}"
            elif line.startswith("vn "):
                x, y, z = R @ _floats(line[3:])[:3]
                line = f"vn {x:.9f} {y:.9f} {z:.9f}"
            lines.append(line)
        f.write_text("\n".join(lines) + "\n")
    (dst / "mobility.urdf").write_text(urdf)
    return dst
