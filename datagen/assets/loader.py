"""Load a PartNet-Mobility-layout model folder into an ArticulatedModel.

In: a folder with ``mobility.urdf``, ``meta.json``, ``semantics.txt`` (and meshes).
Out: parts (SPEC.md section 2) with meshes and joints in the canonical object frame at
the closed state. The kinematic tree, joint types, limits and link poses come from
SAPIEN's URDF loader in a PhysX-only scene (no render device); the visual meshes come
from yourdfpy's parse of the same file and are read by trimesh.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..categories import PARTNET_TO_CATEGORY
from ..config import FreezeConfig
from ..geometry import foot_on_line, rigid, rot_y, rpy_matrix, transform_points
from .kinematics import Kinematics
from .model import ArticulatedModel, AssetError, ModelJoint, ModelPart, Visual, mesh_points
from .urdf import Link, model_checksum, parse_urdf, read_meta, read_semantics

# PartNet-Mobility roots every model with a fixed joint of this rpy, which turns the
# mesh frame (y up, front +z) into SAPIEN's z-up frame; undoing it gives our object frame.
OBJECT_FROM_BASE_ROTATION = rpy_matrix((np.pi / 2, 0.0, -np.pi / 2)).T


CLOSED_TIE = 0.10  # relative union-volume difference treated as a tie (fixtures differ by >= 19%)


class UnsupportedCategory(AssetError):
    """The model's category is not one of the ten; it is reported and skipped."""


def _group_parts(links: dict[str, Link], semantics, freeze: FreezeConfig, urdf: Path,
                 allowed: tuple[str, ...] | None = None, category: str = ""):
    """Assign every link to a part: base, or the articulated link it hangs from. A joint of a
    type the category does not have (``allowed``, the paper's table) is frozen into the base."""
    children: dict[str, list[str]] = {n: [] for n in links}
    roots = []
    for n, l in links.items():
        if l.parent is None:
            roots.append(n)
        else:
            if l.parent not in links:
                raise AssetError(f"{urdf}: joint '{l.joint_name}': parent link '{l.parent}' does not exist")
            children[l.parent].append(n)
    if len(roots) != 1:
        raise AssetError(f"{urdf}: expected one root link, found {roots}")
    owner: dict[str, str] = {}  # link -> part root link ('' = base)
    frozen = []
    stack = [(roots[0], "")]
    while stack:
        name, part = stack.pop()
        l = links[name]
        label = semantics.get(name, ("", name))[1]
        l.label = label
        if l.parent is not None and part == "" and l.joint_type != "fixed":
            reason = None
            moving = "revolute" if l.joint_type == "continuous" else l.joint_type
            if l.joint_type == "continuous" and freeze.continuous:
                reason = "continuous joint"
            elif label in freeze.labels:
                reason = f"label '{label}'"
            elif allowed is not None and moving not in allowed:
                reason = f"{category} has no {moving} joints (the paper's table)"
            if reason is None:
                part = name
            else:
                frozen.append({"link": name, "joint": l.joint_name, "into": "base", "reason": reason})
        elif l.parent is not None and part != "" and l.joint_type != "fixed":
            frozen.append({"link": name, "joint": l.joint_name, "into": part, "reason": "below an articulated part"})
        owner[name] = part
        stack.extend((c, part) for c in sorted(children[name], reverse=True))
    return owner, frozen


def _vertices(visuals, base_from_link: dict[str, np.ndarray], max_points: int = 4000) -> np.ndarray:
    """Vertices of (link, mesh, link_from_mesh) visuals in the base frame."""
    return mesh_points(((path, base_from_link[link] @ T) for link, path, T in visuals), max_points)


def _union_volume(a: np.ndarray, b: np.ndarray) -> float:
    pts = np.concatenate([a, b])
    return float(np.prod(pts.max(0) - pts.min(0)))


def load_model(model_dir: str | Path, freeze: FreezeConfig | None = None, model_id: str | None = None,
               source: str = "partnet", rules: dict | None = None, yaw_deg: float = 0.0) -> ArticulatedModel:
    """Load one model folder; raise AssetError (or UnsupportedCategory) naming the problem.

    ``rules`` (category -> CategoryRule) freeze joints of types the category does not keep;
    ``yaw_deg`` turns the model about +y (the manifest's alignment, so its front faces +z)."""
    model_dir = Path(os.path.abspath(model_dir))  # symlinks kept: paths stay under their root
    freeze = freeze or FreezeConfig()
    urdf = model_dir / "mobility.urdf"
    if not urdf.exists():
        raise AssetError(f"{urdf}: mobility.urdf is missing")
    meta = read_meta(model_dir)
    pm_cat = meta["model_cat"]
    if pm_cat not in PARTNET_TO_CATEGORY:
        raise UnsupportedCategory(f"{model_dir / 'meta.json'}: model_cat '{pm_cat}' is not one of the ten categories")
    category = PARTNET_TO_CATEGORY[pm_cat]
    model_id = model_id or (f"pm-{model_dir.name}" if source == "partnet" else model_dir.name)
    links = parse_urdf(urdf)
    allowed = tuple(rules[category].joint_types) if rules and category in rules else None
    owner, frozen = _group_parts(links, read_semantics(model_dir), freeze, urdf, allowed, category)
    kin = Kinematics(urdf)
    for name in links:
        if name not in kin.links:
            raise AssetError(f"{urdf}: link '{name}' is not in SAPIEN's articulation")
    m = _Model(urdf, links, kin, *_part_groups(links, owner, urdf), _rest_state(links))
    kin.set(m.q)
    if freeze.min_size > 0:
        frozen += _freeze_small(m, freeze.min_size)
    base_pts = _vertices(m.visuals(m.groups[""]), {n: kin.link_pose(n) for n in links})
    closed = {}
    for r in m.part_roots:
        closed[r] = _closed_state(m, r, base_pts)
        m.q[r] = closed[r].q
    parts = _assemble_parts(m, closed, yaw_deg)
    return ArticulatedModel(model_id, category, source, str(model_dir), parts, frozen, pm_cat, model_checksum(model_dir),
                            yaw_deg)


@dataclass
class _Model:
    """A URDF on the way to an ArticulatedModel: its links, SAPIEN's kinematics, the part each
    link belongs to (root link -> members; "" the base) and the joint values it rests at."""

    urdf: Path
    links: dict[str, Link]
    kin: Kinematics
    part_roots: list[str]
    groups: dict[str, list[str]]
    q: dict[str, float]

    def visuals(self, members) -> list:
        """(link, mesh path, link_from_mesh) of the member links."""
        return [(n, path, T) for n in members for path, T in self.links[n].visuals]


@dataclass
class _Closed:
    """Where a part's joint is closed, which way it opens (+1 / -1) and how far it can."""

    q: float
    sign: float
    open_range: float


def _part_groups(links: dict[str, Link], owner: dict[str, str], urdf: Path) -> tuple[list[str], dict[str, list[str]]]:
    """The articulated parts' root links (shallow first) and each part's links, root first."""
    part_roots = sorted({p for p in owner.values() if p}, key=lambda n: (len(n), n))
    groups = {"": [n for n in links if owner[n] == ""]}
    for r in part_roots:
        groups[r] = [r] + [n for n in links if owner[n] == r and n != r]
    for r, members in groups.items():
        if not any(links[n].visuals for n in members):
            what = "base" if r == "" else f"part at link '{r}'"
            raise AssetError(f"{urdf}: {what} has no visual geometry")
    return part_roots, groups


def _rest_state(links: dict[str, Link]) -> dict[str, float]:
    """Frozen and fixed joints rest at 0 (clipped into their limits); an unfrozen turntable
    (continuous) becomes a revolute joint over a full turn from its rest pose."""
    q: dict[str, float] = {}
    for name, link in links.items():
        if link.joint_type in ("revolute", "prismatic"):
            q[name] = float(np.clip(0.0, link.lower, link.upper))
        elif link.joint_type == "continuous":
            link.joint_type, link.lower, link.upper = "revolute", 0.0, 2 * np.pi
    return q


def _freeze_small(m: _Model, min_size: float) -> list[dict]:
    """Parts whose largest side is below ``min_size`` join the base; returns the freeze records."""
    poses = {n: m.kin.link_pose(n) for n in m.links}
    frozen = []
    for r in list(m.part_roots):
        pts = _vertices(m.visuals(m.groups[r]), poses)
        if np.max(pts.max(0) - pts.min(0)) < min_size:
            m.part_roots.remove(r)
            m.groups[""] += m.groups.pop(r)
            frozen.append({"link": r, "joint": m.links[r].joint_name, "into": "base",
                           "reason": f"smaller than {min_size} m"})
    return frozen


def _closed_state(m: _Model, r: str, base_pts: np.ndarray) -> _Closed:
    """Closed = most compact with the body; near-ties (a door folding flat against the body
    below it) go to the state nearest the mesh's rest pose q = 0."""
    link = m.links[r]
    low, high = link.lower, link.upper
    if high - low < 1e-9:
        raise AssetError(f"{m.urdf}: joint '{link.joint_name}': limits [{low}, {high}] leave no motion")

    def part_pts(value):
        m.kin.set({**m.q, r: value})
        return _vertices(m.visuals(m.groups[r]), {n: m.kin.link_pose(n) for n in m.groups[r]})

    cands = [low, high] + ([0.0] if low < 0.0 < high else [])
    vols = np.array([_union_volume(base_pts, part_pts(c)) for c in cands])
    near = [c for c, v in zip(cands, vols) if v <= vols.min() * (1 + CLOSED_TIE)]
    q_closed = min(near, key=abs)
    if q_closed == low:
        sign = 1.0
    elif q_closed == high:
        sign = -1.0
    else:  # closed inside the range: open towards the side that leaves the body
        step = 0.25 * min(high - q_closed, q_closed - low)
        out_up = _union_volume(base_pts, part_pts(q_closed + step))
        sign = 1.0 if out_up >= _union_volume(base_pts, part_pts(q_closed - step)) else -1.0
    return _Closed(q_closed, sign, (high - q_closed) if sign > 0 else (q_closed - low))


def _object_frame(m: _Model, yaw_deg: float) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The object frame (docs/FORMAT.md: x right, y up, z front, on the floor, centred): the turn
    from the base, object_from_base, and each link's pose in the base at the closed state."""
    m.kin.set(m.q)
    base_from_link = {n: m.kin.link_pose(n) for n in m.links}
    all_pts = _vertices(m.visuals(list(m.links)), base_from_link, max_points=100000)
    turn = rot_y(np.radians(yaw_deg)) @ OBJECT_FROM_BASE_ROTATION
    rotated = all_pts @ turn.T
    low, high = rotated.min(0), rotated.max(0)
    shift = -np.array([(low[0] + high[0]) / 2, low[1], (low[2] + high[2]) / 2])
    return turn, rigid(turn, shift), base_from_link


def _assemble_parts(m: _Model, closed: dict[str, _Closed], yaw_deg: float) -> list[ModelPart]:
    """The base and each articulated part in the object frame: visuals, joint, checked bounds."""
    turn, object_from_base, base_from_link = _object_frame(m, yaw_deg)
    parts = []
    for k, r in enumerate([""] + m.part_roots):
        members = m.groups[r]
        visuals = [Visual(p, object_from_base @ base_from_link[n] @ T, n) for n, p, T in m.visuals(members)]
        if r == "":
            joint = ModelJoint("fixed", np.zeros(3), np.zeros(3))
            name = "base"
        else:
            c = closed[r]
            point, direction = m.kin.joint_frame(r)
            axis = c.sign * (turn @ direction)
            origin = transform_points(object_from_base, point[None])[0]
            link = m.links[r]
            joint = ModelJoint(link.joint_type, axis / np.linalg.norm(axis), origin, link.joint_name, c.q, c.sign,
                          c.open_range)
            name = link.label or r
        part = ModelPart(k, name, members, joint, visuals)
        b = part.bounds()
        if not np.all(np.isfinite(b)) or np.any(b[1] - b[0] <= 1e-6):
            raise AssetError(f"{m.urdf}: part '{name}' (links {members}) has zero size "
                             f"{np.round(b[1] - b[0], 6).tolist()}")
        if joint.type == "revolute":
            joint.origin = foot_on_line(b.mean(0), joint.origin, joint.axis)
        parts.append(part)
    return parts
