"""Read a PartNet-Mobility-layout model folder: URDF links and joints, metadata, semantics.

Errors name the file and the field (``AssetError``), so a broken model among thousands
can be found and fixed or skipped.
"""
from __future__ import annotations

import hashlib
import os
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..fileio import JsonFileError, read_json_object
from .model import AssetError


@dataclass
class Link:
    name: str
    parent: str | None
    joint_name: str
    joint_type: str  # fixed | revolute | prismatic | continuous
    lower: float
    upper: float
    visuals: list[tuple[str, np.ndarray]]  # (absolute mesh path, link_from_mesh)
    label: str


def read_meta(model_dir: Path) -> dict:
    f = model_dir / "meta.json"
    if not f.exists():
        raise AssetError(f"{f}: meta.json is missing")
    try:
        meta = read_json_object(f)
    except JsonFileError as e:
        raise AssetError(str(e)) from None
    if "model_cat" not in meta:
        raise AssetError(f"{f}: missing field 'model_cat'")
    return meta


def read_semantics(model_dir: Path) -> dict[str, tuple[str, str]]:
    """link name -> (joint kind, semantic label), e.g. 'link_0' -> ('hinge', 'door')."""
    f = model_dir / "semantics.txt"
    out = {}
    try:
        text = f.read_text() if f.exists() else ""
    except UnicodeDecodeError:
        raise AssetError(f"{f}: not UTF-8 text") from None
    for n, line in enumerate(text.splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) < 3:
            raise AssetError(f"{f}: line {n} should read '<link> <joint kind> <label>', got {line!r}")
        out[fields[0]] = (fields[1], fields[2])
    return out


def model_checksum(model_dir: Path) -> str:
    """sha256 over the URDF, metadata and every mesh, material and texture file."""
    h = hashlib.sha256()
    files = [model_dir / n for n in ("mobility.urdf", "meta.json", "semantics.txt")]
    for sub in ("textured_objs", "images"):
        if (model_dir / sub).is_dir():
            files += sorted((model_dir / sub).rglob("*"))
    for f in files:
        if f.is_file():
            h.update(f.relative_to(model_dir).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def parse_urdf(urdf: Path) -> dict[str, Link]:
    """Read links, joints and visual meshes, naming the file and field of any fault."""
    import yourdfpy

    try:
        tree = ET.parse(urdf)
    except ET.ParseError as e:
        raise AssetError(f"{urdf}: malformed URDF ({e})") from None
    root = tree.getroot()
    if root.tag != "robot":
        raise AssetError(f"{urdf}: malformed URDF (top element is <{root.tag}>, expected <robot>)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            robot = yourdfpy.URDF.load(str(urdf), build_scene_graph=False, load_meshes=False,
                                       load_collision_meshes=False).robot
    except Exception as e:
        raise AssetError(f"{urdf}: malformed URDF ({e.__class__.__name__}: {e})") from None
    model_dir = urdf.parent
    joints = {j.child: j for j in robot.joints}
    links: dict[str, Link] = {}
    for link in robot.links:
        visuals = []
        for k, v in enumerate(link.visuals):
            if v.geometry is None or v.geometry.mesh is None:
                raise AssetError(f"{urdf}: link '{link.name}' visual {k}: only mesh geometry is supported")
            path = Path(os.path.abspath(model_dir / v.geometry.mesh.filename))
            if not path.exists():
                raise AssetError(f"{urdf}: link '{link.name}': mesh file '{v.geometry.mesh.filename}' is missing")
            T = np.asarray(v.origin if v.origin is not None else np.eye(4), dtype=np.float64)
            if v.geometry.mesh.scale is not None:
                T = T @ np.diag(list(np.broadcast_to(v.geometry.mesh.scale, 3)) + [1.0])
            visuals.append((str(path), T))
        j = joints.get(link.name)
        jtype, lower, upper, jname, parent = "fixed", 0.0, 0.0, "", None
        if j is not None:
            jtype, jname, parent = j.type, j.name, j.parent
            if jtype in ("revolute", "prismatic", "continuous"):
                axis = np.asarray(j.axis if j.axis is not None else [1, 0, 0], dtype=np.float64)
                if not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
                    raise AssetError(f"{urdf}: joint '{j.name}': axis is zero")
            if jtype in ("revolute", "prismatic"):
                if j.limit is None or j.limit.lower is None or j.limit.upper is None:
                    raise AssetError(f"{urdf}: joint '{j.name}': {jtype} joint needs <limit lower= upper=>")
                lower, upper = float(j.limit.lower), float(j.limit.upper)
                if not (np.isfinite(lower) and np.isfinite(upper)) or lower > upper:
                    raise AssetError(f"{urdf}: joint '{j.name}': limit lower={lower} upper={upper} is invalid")
            if jtype not in ("fixed", "revolute", "prismatic", "continuous"):
                raise AssetError(f"{urdf}: joint '{j.name}': type '{jtype}' is not supported")
        links[link.name] = Link(link.name, parent, jname, jtype, lower, upper, visuals, "")
    return links


