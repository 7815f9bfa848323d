"""Instances of a model: horizontal flip, anisotropic resize, random articulation.

In: an ArticulatedModel (closed state, canonical object frame) and a random stream.
Out: an InstanceSpec whose parts carry their closed box, joint (axis, origin, state,
state_max) and the transform of every visual mesh, all in the instance's object frame.

A flip mirrors x; the mirrored hinge keeps "positive opens" by negating the rotation
axis (a reflection reverses the sense of rotation). A resize S stretches the closed
geometry; a hinge line {o + t a} maps to {S o + t S a}, so the joint axis becomes
S a / |S a|, its origin S o, and a prismatic limit scales by |S a|. The part then moves
rigidly about the transformed joint, so a stretched hinge stays a hinge.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..assets.model import ArticulatedModel, Part, load_mesh
from ..config import AugmentConfig
from ..geometry import foot_on_line, joint_motion, normalize, rigid, rot_y, transform_points

FLIP = np.diag([-1.0, 1.0, 1.0, 1.0])


def asset_id(model_id: str, flip: bool) -> str:
    """A flipped model is its own asset (its shapes differ)."""
    return f"{model_id}-flip" if flip else model_id


@dataclass
class VisualSpec:
    """One visual mesh of a part: its file and its placement in the instance's object frame
    at the closed state (flip and scale applied)."""

    mesh: str
    object_from_mesh: list  # 4x4

    def to_json(self) -> dict:
        return {"mesh": self.mesh, "object_from_mesh": self.object_from_mesh}

    @classmethod
    def from_json(cls, d: dict) -> "VisualSpec":
        return cls(d["mesh"], d["object_from_mesh"])


@dataclass
class PartSpec:
    """One part of one instance, in the instance's object frame."""

    index: int
    name: str
    joint_type: str
    axis: list
    origin: list
    state: float
    state_max: float
    box_center: list  # closed-state box (rotation = identity in the object frame)
    box_size: list
    visuals: list[VisualSpec]

    def motion(self, state: float | None = None) -> np.ndarray:
        """object_from_object motion of this part at ``state`` (default: current)."""
        s = self.state if state is None else state
        return joint_motion(self.joint_type, self.axis, self.origin, s)

    def points(self, state: float | None = None, max_points: int = 5000) -> np.ndarray:
        """Surface vertices (object frame) at ``state``; subsampled evenly for sweeps."""
        M = self.motion(state)
        pts = []
        for v in self.visuals:
            verts = load_mesh(v.mesh).vertices
            if len(verts) > max_points:
                verts = verts[np.linspace(0, len(verts) - 1, max_points).astype(int)]
            pts.append(transform_points(M @ np.asarray(v.object_from_mesh), verts))
        return np.concatenate(pts)

    def sweep_points(self, step: float = np.radians(10), max_points: int = 2000) -> np.ndarray:
        """Vertices at states from closed to current: the space the opening moves through."""
        if self.joint_type == "revolute" and self.state > 0:
            states = np.append(np.arange(0.0, self.state, step), self.state)
        elif self.joint_type == "prismatic" and self.state > 0:
            states = np.array([0.0, self.state])
        else:
            states = np.array([self.state])
        base = hull_points(self.points(0.0, max_points))
        return np.concatenate([transform_points(self.motion(s), base) for s in states])

    def to_json(self) -> dict:
        return {
            "index": self.index,
            "name": self.name,
            "joint": {
                "type": self.joint_type,
                "axis": [float(x) for x in self.axis],
                "origin": [float(x) for x in self.origin],
                "state": float(self.state),
                "state_max": float(self.state_max),
            },
            "box_closed": {"center": [float(x) for x in self.box_center], "size": [float(x) for x in self.box_size]},
            "visuals": [v.to_json() for v in self.visuals],
        }

    @classmethod
    def from_json(cls, d: dict) -> "PartSpec":
        j = d["joint"]
        return cls(d["index"], d["name"], j["type"], j["axis"], j["origin"], j["state"], j["state_max"],
                   d["box_closed"]["center"], d["box_closed"]["size"], [VisualSpec.from_json(v) for v in d["visuals"]])


@dataclass
class InstanceSpec:
    model_id: str
    category: str
    flip: bool
    scale: list
    parts: list[PartSpec]
    yaw: float = 0.0
    position: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    id: int = 0

    @property
    def asset(self) -> str:
        return asset_id(self.model_id, self.flip)

    def world_from_object(self) -> np.ndarray:
        return rigid(rot_y(self.yaw), self.position)

    def linear(self) -> np.ndarray:
        """4x4 map from the model's frame to the instance's object frame: scale after flip."""
        return linear_map(self.flip, self.scale)

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "model": self.model_id,
            "asset": self.asset,
            "category": self.category,
            "flip": bool(self.flip),
            "scale": [float(x) for x in self.scale],
            "yaw": float(self.yaw),
            "position": [float(x) for x in self.position],
            "parts": [p.to_json() for p in self.parts],
        }

    @classmethod
    def from_json(cls, d: dict) -> "InstanceSpec":
        return cls(d["model"], d["category"], d["flip"], d["scale"], [PartSpec.from_json(p) for p in d["parts"]],
                   d["yaw"], d["position"], d["id"])


def linear_map(flip: bool, scale) -> np.ndarray:
    return np.diag(list(np.asarray(scale, dtype=np.float64)) + [1.0]) @ (FLIP if flip else np.eye(4))


def transformed_joint(part: Part, L: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Axis, origin and length factor of a part's joint under the linear map L (flip, scale)."""
    a = np.asarray(part.joint.axis, dtype=np.float64)
    La = L @ a
    factor = float(np.linalg.norm(La))
    axis = La / factor
    if part.joint.type == "revolute" and np.linalg.det(L) < 0:
        axis = -axis  # a reflection reverses the sense of rotation
    origin = L @ np.asarray(part.joint.origin, dtype=np.float64)
    return axis, origin, factor


def part_points(part: Part, L4: np.ndarray, max_points: int = 20000) -> np.ndarray:
    """Surface vertices of a part at the closed state under the 4x4 map L4."""
    pts = []
    for v in part.visuals:
        verts = load_mesh(v.mesh).vertices
        if len(verts) > max_points:
            verts = verts[np.linspace(0, len(verts) - 1, max_points).astype(int)]
        pts.append(transform_points(L4 @ v.object_from_mesh, verts))
    return np.concatenate(pts)


def hull_points(points: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull (fewer points for sweeps); the points if degenerate."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        return points


def revolute_floor_limit(points: np.ndarray, axis, origin, max_angle: float, floor: float = 0.0,
                         step: float = np.radians(0.5)) -> float:
    """Largest angle in [0, max_angle] up to which the rotating points stay above ``floor``.

    The points' heights are exact functions of the angle, so a fine grid finds the first
    crossing and bisection pins it down to 1e-6 rad. A part already touching the floor
    when closed keeps its closed height as the floor.
    """
    a = normalize(axis)
    o = np.asarray(origin, dtype=np.float64)
    v = points - o
    floor = min(floor, float(points[:, 1].min()) - 1e-9)
    axv = np.cross(a, v)
    adv = v @ a

    def min_y(theta):
        th = np.atleast_1d(theta)[:, None]
        y = o[1] + np.cos(th) * v[:, 1] + np.sin(th) * axv[:, 1] + (1 - np.cos(th)) * adv * a[1]
        return y.min(axis=1)

    grid = np.append(np.arange(0.0, max_angle, step), max_angle)
    ok = min_y(grid) >= floor
    if ok.all():
        return float(max_angle)
    first_bad = int(np.argmin(ok))
    lo, hi = grid[first_bad - 1], grid[first_bad]
    while hi - lo > 1e-6:
        mid = 0.5 * (lo + hi)
        if min_y(mid)[0] >= floor:
            lo = mid
        else:
            hi = mid
    return float(lo)


def sample_scale(model: ArticulatedModel, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Per-axis factors that give the instance side lengths drawn from the category's range."""
    if cfg.resize == "none":
        return np.ones(3)
    b = model.bounds()
    size = b[1] - b[0]
    r = cfg.sizes[model.category]
    target = np.array([rng.uniform(*r.width), rng.uniform(*r.height), rng.uniform(*r.depth)])
    return target / size


def make_instance(model: ArticulatedModel, flip: bool, scale, states=None, cfg: AugmentConfig | None = None,
                  rng: np.random.Generator | None = None) -> InstanceSpec:
    """Build an instance with the given flip and scale.

    ``states`` maps part index to a joint state; parts not in it draw U(0, state_max)
    from ``rng`` (or stay closed without one).
    """
    cfg = cfg or AugmentConfig()
    states = states or {}
    scale = np.asarray(scale, dtype=np.float64)
    L4 = linear_map(flip, scale)
    L = L4[:3, :3]
    parts = []
    for p in model.parts:
        b = p.bounds()
        corners = np.array([[b[i][0], b[j][1], b[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) @ L.T
        lo, hi = corners.min(0), corners.max(0)
        center, size = (lo + hi) / 2, hi - lo
        visuals = [VisualSpec(v.mesh, (L4 @ v.object_from_mesh).tolist()) for v in p.visuals]
        if p.joint.type == "fixed":
            axis, origin, smax = np.zeros(3), center, 0.0
        else:
            axis, origin, factor = transformed_joint(p, L)
            if p.joint.type == "revolute":
                origin = foot_on_line(center, origin, axis)
                limit = min(np.radians(cfg.revolute_max_deg), 2 * np.pi)
                pts = hull_points(part_points(p, L4))
                smax = revolute_floor_limit(pts, axis, origin, limit, cfg.floor_clearance,
                                            np.radians(cfg.sweep_step_deg))
            else:
                origin = center
                smax = p.joint.range * factor
        if p.index in states:
            state = float(np.clip(states[p.index], 0.0, smax))
        elif rng is not None and smax > 0:
            state = float(rng.uniform(0.0, smax))
        else:
            state = 0.0
        parts.append(PartSpec(p.index, p.name, p.joint.type, axis.tolist(), np.asarray(origin).tolist(), state,
                              float(smax), center.tolist(), size.tolist(), visuals))
    return InstanceSpec(model.model_id, model.category, bool(flip), scale.tolist(), parts)


def sample_instance(model: ArticulatedModel, rng: np.random.Generator, cfg: AugmentConfig) -> InstanceSpec:
    """Random flip, resize from the category's size range, and articulation U(0, d_max)."""
    flip = bool(rng.random() < cfg.flip_probability)
    scale = sample_scale(model, rng, cfg)
    return make_instance(model, flip, scale, cfg=cfg, rng=rng)

