"""Load a PartNet-Mobility-layout model folder into an ArticulatedModel.

In: a folder with ``mobility.urdf``, ``meta.json``, ``semantics.txt`` (and meshes).
Out: parts (SPEC.md section 2) with meshes and joints in the canonical object frame at
the closed state. The kinematic tree, joint types, limits and link poses come from
SAPIEN's URDF loader in a PhysX-only scene (no render device); the visual meshes come
from yourdfpy's parse of the same file and are read by trimesh.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..categories import PARTNET_TO_CATEGORY
from ..config import FreezeConfig
from ..geometry import foot_on_line, rigid, rot_y, rpy_matrix, transform_points
from .kinematics import Kinematics
from .model import ArticulatedModel, AssetError, Joint, Part, Visual, load_mesh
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
    pts = []
    for link, path, T in visuals:
        v = load_mesh(path).vertices
        if len(v) > max_points:
            v = v[np.linspace(0, len(v) - 1, max_points).astype(int)]
        pts.append(transform_points(base_from_link[link] @ T, v))
    return np.concatenate(pts) if pts else np.zeros((0, 3))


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
    semantics = read_semantics(model_dir)
    links = parse_urdf(urdf)
    allowed = tuple(rules[category].joint_types) if rules and category in rules else None
    owner, frozen = _group_parts(links, semantics, freeze, urdf, allowed, category)
    kin = Kinematics(urdf)
    for name in links:
        if name not in kin.links:
            raise AssetError(f"{urdf}: link '{name}' is not in SAPIEN's articulation")

    part_roots = sorted({p for p in owner.values() if p}, key=lambda n: (len(n), n))
    groups = {"": [n for n in links if owner[n] == ""]}
    for r in part_roots:  # the part's root link first
        groups[r] = [r] + [n for n in links if owner[n] == r and n != r]
    for r, members in groups.items():
        if not any(links[n].visuals for n in members):
            what = "base" if r == "" else f"part at link '{r}'"
            raise AssetError(f"{urdf}: {what} has no visual geometry")

    # Frozen and fixed joints rest at 0 (clipped into their limits).
    q: dict[str, float] = {}
    for name, l in links.items():
        if l.joint_type in ("revolute", "prismatic"):
            q[name] = float(np.clip(0.0, l.lower, l.upper))
        elif l.joint_type == "continuous":  # an unfrozen turntable turns freely from its rest pose
            l.joint_type, l.lower, l.upper = "revolute", 0.0, 2 * np.pi

    def vis(members):
        return [(n, p, T) for n in members for p, T in links[n].visuals]

    kin.set(q)
    poses = {n: kin.link_pose(n) for n in links}
    if freeze.min_size > 0:
        for r in list(part_roots):
            pts = _vertices(vis(groups[r]), poses)
            if np.max(pts.max(0) - pts.min(0)) < freeze.min_size:
                part_roots.remove(r)
                groups[""] += groups.pop(r)
                frozen.append({"link": r, "joint": links[r].joint_name, "into": "base",
                               "reason": f"smaller than {freeze.min_size} m"})
    base_pts = _vertices(vis(groups[""]), poses)

    closed: dict[str, tuple[float, float, float]] = {}  # part root -> (q_closed, sign, range)
    for r in part_roots:
        l = links[r]
        lo, hi = l.lower, l.upper
        if hi - lo < 1e-9:
            raise AssetError(f"{urdf}: joint '{l.joint_name}': limits [{lo}, {hi}] leave no motion")

        def part_pts(value):
            kin.set({**q, r: value})
            return _vertices(vis(groups[r]), {n: kin.link_pose(n) for n in groups[r]})

        # Closed = most compact with the body; near-ties (a door folding flat against
        # the body below it) go to the state nearest the mesh's rest pose q = 0.
        cands = [lo, hi] + ([0.0] if lo < 0.0 < hi else [])
        vols = np.array([_union_volume(base_pts, part_pts(c)) for c in cands])
        near = [c for c, v in zip(cands, vols) if v <= vols.min() * (1 + CLOSED_TIE)]
        qc = min(near, key=abs)
        if qc == lo:
            sign = 1.0
        elif qc == hi:
            sign = -1.0
        else:  # closed inside the range: open towards the side that leaves the body
            step = 0.25 * min(hi - qc, qc - lo)
            sign = 1.0 if _union_volume(base_pts, part_pts(qc + step)) >= _union_volume(base_pts, part_pts(qc - step)) else -1.0
        rng_ = (hi - qc) if sign > 0 else (qc - lo)
        closed[r] = (qc, sign, rng_)
        q[r] = qc

    kin.set(q)
    base_from_link = {n: kin.link_pose(n) for n in links}
    all_pts = _vertices(vis(list(links)), base_from_link, max_points=100000)
    turn = rot_y(np.radians(yaw_deg)) @ OBJECT_FROM_BASE_ROTATION
    rotated = all_pts @ turn.T
    lo_, hi_ = rotated.min(0), rotated.max(0)
    shift = -np.array([(lo_[0] + hi_[0]) / 2, lo_[1], (lo_[2] + hi_[2]) / 2])
    object_from_base = rigid(turn, shift)

    parts = []
    for k, r in enumerate([""] + part_roots):
        members = groups[r]
        visuals = [Visual(p, object_from_base @ base_from_link[n] @ T, n) for n, p, T in vis(members)]
        if r == "":
            joint = Joint("fixed", np.zeros(3), np.zeros(3))
            name = "base"
        else:
            qc, sign, rng_ = closed[r]
            point, direction = kin.joint_frame(r)
            axis = sign * (turn @ direction)
            origin = transform_points(object_from_base, point[None])[0]
            jt = links[r].joint_type
            joint = Joint(jt, axis / np.linalg.norm(axis), origin, links[r].joint_name, qc, sign, rng_)
            name = links[r].label or r
        part = Part(k, name, members, joint, visuals)
        b = part.bounds()
        if not np.all(np.isfinite(b)) or np.any(b[1] - b[0] <= 1e-6):
            raise AssetError(f"{urdf}: part '{name}' (links {members}) has zero size {np.round(b[1] - b[0], 6).tolist()}")
        if joint.type == "revolute":
            joint.origin = foot_on_line(b.mean(0), joint.origin, joint.axis)
        parts.append(part)
    return ArticulatedModel(model_id, category, source, str(model_dir), parts, frozen, pm_cat, model_checksum(model_dir),
                            yaw_deg)
