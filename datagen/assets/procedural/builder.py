"""Write articulated models in the PartNet-Mobility layout from simple solids.

Geometry is given in the object frame (x right, y up from the floor, z front). The
writer reproduces what PartNet-Mobility files look like: a ``base`` link rotated into
SAPIEN's z-up frame by the same fixed joint, child link frames at their joint origins,
visual origins offsetting the meshes back, OBJ + MTL with UVs, ``meta.json``,
``semantics.txt`` and ``mobility_v2.json``. The loader then reads them like any real
model, so procedural and real models share one path.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from ...categories import CATEGORY_TO_PARTNET
from ...geometry import rigid
from ...mesh import uv_mapped


@dataclass
class Material:
    name: str
    color: tuple[float, float, float]
    roughness: float = 0.5
    metallic: float = 0.0
    texture: str | None = None  # file name under images/
    opacity: float = 1.0


@dataclass
class JointDef:
    type: str  # revolute | prismatic | continuous | fixed
    axis: tuple[float, float, float]
    origin: tuple[float, float, float]
    upper: float = 0.0
    reversed: bool = False  # write it closed at the upper limit (axis negated, limits [-upper, 0])


@dataclass
class LinkDef:
    name: str
    label: str
    kind: str  # PartNet joint kind: heavy, hinge, slider, free, static
    parent: str | None
    joint: JointDef | None
    pieces: list[tuple[trimesh.Trimesh, str]] = field(default_factory=list)


def box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(extents=hi - lo, transform=rigid(None, (lo + hi) / 2))


def cylinder(center, radius: float, length: float, axis: str = "z", sections: int = 24) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=sections)
    R = {"z": np.eye(3), "y": np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]]), "x": np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0.0]])}[axis]
    m.apply_transform(rigid(R, center))
    return m


def ring(center, r_in: float, r_out: float, length: float, axis: str = "z", sections: int = 24) -> trimesh.Trimesh:
    """A closed tube (drums, porthole rims)."""
    m = trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=length, sections=sections)
    R = {"z": np.eye(3), "y": np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]])}[axis]
    m.apply_transform(rigid(R, center))
    return m


def hollow_box(lo, hi, t: float, open_face: str | tuple = "front") -> list[trimesh.Trimesh]:
    """The panels of a box with one face (or several) open ('front' = +z, 'top' = +y).

    Panels meet without overlapping: overlapping panels would leave coplanar duplicate
    faces on the outside, which render as shadow acne (a face shadowing its twin).
    """
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    opened = {open_face} if isinstance(open_face, str) else set(open_face)
    bottom = "bottom" not in opened
    top = "top" not in opened
    ya, yb = y0 + (t if bottom else 0.0), y1 - (t if top else 0.0)
    back = "back" not in opened
    front = "front" not in opened
    panels = []
    if bottom:
        panels.append(((x0, y0, z0), (x1, y0 + t, z1)))
    if top:
        panels.append(((x0, y1 - t, z0), (x1, y1, z1)))
    panels.append(((x0, ya, z0), (x0 + t, yb, z1)))
    panels.append(((x1 - t, ya, z0), (x1, yb, z1)))
    if back:
        panels.append(((x0 + t, ya, z0), (x1 - t, yb, z0 + t)))
    if front:
        panels.append(((x0 + t, ya, z1 - t), (x1 - t, yb, z1)))
    return [box(a, b) for a, b in panels]


def frame(x0, x1, y0, y1, z0, z1, fw: float) -> list[trimesh.Trimesh]:
    """A rectangular frame (door window surround) of four bars that do not overlap."""
    return [box((x0, y0, z0), (x1, y0 + fw, z1)), box((x0, y1 - fw, z0), (x1, y1, z1)),
            box((x0, y0 + fw, z0), (x0 + fw, y1 - fw, z1)), box((x1 - fw, y0 + fw, z0), (x1, y1 - fw, z1))]


def bar_handle(center, length: float, along: str, standoff: float = 0.03, radius: float = 0.008) -> list[trimesh.Trimesh]:
    """A bar handle on a front face (+z) with two posts."""
    c = np.asarray(center, float)
    ax = {"x": 0, "y": 1}[along]
    out = []
    bar_c = c + np.array([0, 0, standoff])
    half = np.zeros(3)
    half[ax] = length / 2
    half_other = np.full(3, radius)
    half_other[ax] = length / 2
    out.append(box(bar_c - half_other, bar_c + half_other))
    for s in (-0.8, 0.8):
        p = c + s * half
        out.append(box(p - np.array([radius, radius, 0]) * 0.9, p + np.array([radius * 0.9, radius * 0.9, standoff])))
    return out


def wood_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    base = np.array(rng.choice([[0.55, 0.38, 0.22], [0.72, 0.56, 0.38], [0.36, 0.23, 0.14], [0.83, 0.70, 0.52]]))
    y, x = np.mgrid[0:size, 0:size] / size
    warp = 0.02 * np.sin(2 * np.pi * (x * rng.uniform(1, 3) + rng.random())) + 0.01 * rng.standard_normal((size, size)).cumsum(1) / size
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (y + warp) * rng.uniform(18, 40))
    img = base[None, None] * (0.8 + 0.25 * grain[..., None])
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


class ModelBuilder:
    """Collects links, solids and materials, then writes one model folder."""

    def __init__(self, category: str, model_id: str, rng: np.random.Generator):
        self.category = category
        self.model_id = model_id
        self.rng = rng
        self.links: list[LinkDef] = []
        self.materials: dict[str, Material] = {}
        self.textures: dict[str, np.ndarray] = {}
        self.body = self.link(f"{category}_body", "heavy", None, None)

    def link(self, label, kind, parent, joint) -> LinkDef:
        ld = LinkDef(f"link_{len(self.links)}", label, kind, parent.name if parent is not None else None, joint)
        self.links.append(ld)
        return ld

    def material(self, name: str, color, roughness=0.5, metallic=0.0, texture: np.ndarray | None = None,
                 opacity: float = 1.0) -> str:
        tex = None
        if texture is not None:
            tex = f"{name}.png"
            self.textures[tex] = texture
        self.materials[name] = Material(name, tuple(float(c) for c in color), roughness, metallic, tex, opacity)
        return name

    def add(self, link: LinkDef, meshes, material: str) -> None:
        for m in meshes if isinstance(meshes, (list, tuple)) else [meshes]:
            link.pieces.append((m, material))

    def articulated(self, label: str, kind: str, jtype: str, axis, origin, upper: float, *, parent: LinkDef | None = None,
                    reversed_: bool | None = None) -> LinkDef:
        if reversed_ is None:
            reversed_ = bool(self.rng.random() < 0.25)
        j = JointDef(jtype, tuple(float(a) for a in axis), tuple(float(o) for o in origin), float(upper), reversed_)
        return self.link(label, kind, parent or self.body, j)

    # Writing -----------------------------------------------------------------
    def write(self, out_dir: Path) -> Path:
        d = Path(out_dir) / self.model_id
        (d / "textured_objs").mkdir(parents=True, exist_ok=True)
        if self.textures:
            (d / "images").mkdir(exist_ok=True)
            for name, img in self.textures.items():
                Image.fromarray(img).save(d / "images" / name)
        origin_of = {ld.name: np.zeros(3) for ld in self.links}
        for ld in self.links:
            if ld.joint is not None:
                origin_of[ld.name] = np.asarray(ld.joint.origin, float)
        urdf = ['<?xml version="1.0" ?>', f'<robot name="{self.model_id}">', '\t<link name="base"/>']
        v2 = []
        for k, ld in enumerate(self.links):
            if not ld.pieces:
                raise ValueError(f"{self.model_id}: link {ld.name} ({ld.label}) has no geometry")
            obj = f"{ld.name}.obj"
            self._write_obj(d / "textured_objs" / obj, ld.pieces)
            off = " ".join(f"{-x:.9g}" for x in origin_of[ld.name])
            urdf.append(f'\t<link name="{ld.name}">')
            for tag in ("visual", "collision"):
                urdf.append(f'\t\t<{tag}{" name=" + chr(34) + ld.label + chr(34) if tag == "visual" else ""}>')
                urdf.append(f'\t\t\t<origin xyz="{off}"/>')
                urdf.append(f'\t\t\t<geometry><mesh filename="textured_objs/{obj}"/></geometry>')
                urdf.append(f"\t\t</{tag}>")
            urdf.append("\t</link>")
            if ld.joint is None:
                urdf.append(f'\t<joint name="joint_{k}" type="fixed">')
                urdf.append('\t\t<origin rpy="1.570796326794897 0 -1.570796326794897" xyz="0 0 0"/>')
                urdf.append(f'\t\t<child link="{ld.name}"/>\n\t\t<parent link="base"/>\n\t</joint>')
                v2.append({"id": k, "parent": -1, "joint": "heavy", "name": ld.label, "parts": [], "jointData": {}})
                continue
            j = ld.joint
            rel = origin_of[ld.name] - origin_of[ld.parent]
            axis = -np.asarray(j.axis) if j.reversed else np.asarray(j.axis)
            lo, hi = (-j.upper, 0.0) if j.reversed else (0.0, j.upper)
            urdf.append(f'\t<joint name="joint_{k}" type="{j.type}">')
            urdf.append(f'\t\t<origin xyz="{" ".join(f"{x:.9g}" for x in rel)}"/>')
            urdf.append(f'\t\t<axis xyz="{" ".join(f"{x:.9g}" for x in axis)}"/>')
            urdf.append(f'\t\t<child link="{ld.name}"/>\n\t\t<parent link="{ld.parent}"/>')
            if j.type in ("revolute", "prismatic"):
                urdf.append(f'\t\t<limit lower="{lo:.9g}" upper="{hi:.9g}"/>')
            urdf.append("\t</joint>")
            parent_id = [x.name for x in self.links].index(ld.parent)
            scale = 180 / np.pi if j.type != "prismatic" else 1.0
            v2.append({"id": k, "parent": parent_id, "joint": ld.kind, "name": ld.label, "parts": [],
                       "jointData": {"axis": {"origin": list(j.origin), "direction": axis.tolist()},
                                     "limit": {"a": lo * scale, "b": hi * scale, "noLimit": j.type == "continuous"}}})
        urdf.append("</robot>")
        (d / "mobility.urdf").write_text("\n".join(urdf) + "\n")
        (d / "semantics.txt").write_text("".join(f"{ld.name} {ld.kind} {ld.label}\n" for ld in self.links))
        (d / "mobility_v2.json").write_text(json.dumps(v2))
        meta = {"model_cat": CATEGORY_TO_PARTNET[self.category], "model_id": self.model_id, "source": "procedural",
                "version": "1"}
        (d / "meta.json").write_text(json.dumps(meta))
        return d

    def _write_obj(self, path: Path, pieces) -> None:
        mtl = path.with_suffix(".mtl")
        used = []
        lines = [f"mtllib {mtl.name}"]
        n = 0
        for k, (mesh, mat) in enumerate(pieces):
            v, uv, f = uv_mapped(mesh, scale=0.5)
            lines.append(f"o piece_{k}")
            lines += [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
            lines += [f"vt {a:.5f} {b:.5f}" for a, b in uv]
            lines.append(f"usemtl {mat}")
            lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f + 1 + n]
            n += len(v)
            if mat not in used:
                used.append(mat)
        path.write_text("\n".join(lines) + "\n")
        out = []
        for name in used:
            m = self.materials[name]
            out += [f"newmtl {name}", "Ka 0 0 0", f"Kd {m.color[0]:.4f} {m.color[1]:.4f} {m.color[2]:.4f}",
                    f"Ks {0.5 * (1 - m.roughness):.3f} {0.5 * (1 - m.roughness):.3f} {0.5 * (1 - m.roughness):.3f}",
                    f"Ns {max(1.0, 900 * (1 - m.roughness) ** 2):.1f}", f"d {m.opacity:.3f}", "illum 2"]
            if m.metallic:
                out.append(f"Pm {m.metallic:.3f}")
            out.append(f"Pr {m.roughness:.3f}")
            if m.texture:
                out.append(f"map_Kd ../images/{m.texture}")
            out.append("")
        mtl.write_text("\n".join(out))
