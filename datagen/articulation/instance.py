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

from ..assets.model import ArticulatedModel, ModelPart, mesh_points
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
        return mesh_points(((v.mesh, M @ np.asarray(v.object_from_mesh)) for v in self.visuals), max_points)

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


def transformed_joint(part: ModelPart, L: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Axis, origin and length factor of a part's joint under the linear map L (flip, scale)."""
    a = np.asarray(part.joint.axis, dtype=np.float64)
    La = L @ a
    factor = float(np.linalg.norm(La))
    axis = La / factor
    if part.joint.type == "revolute" and np.linalg.det(L) < 0:
        axis = -axis  # a reflection reverses the sense of rotation
    origin = L @ np.asarray(part.joint.origin, dtype=np.float64)
    return axis, origin, factor


def part_points(part: ModelPart, L4: np.ndarray, max_points: int = 20000) -> np.ndarray:
    """Surface vertices of a part at the closed state under the 4x4 map L4."""
    return mesh_points(((v.mesh, L4 @ v.object_from_mesh) for v in part.visuals), max_points)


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


def overall_size_range(cfg: AugmentConfig, category: str) -> tuple[float, float]:
    """A category's range of overall size (geometric mean of the three sides), from its
    per-side real-world ranges."""
    r = cfg.sizes[category]
    lo = np.array([r.width[0], r.height[0], r.depth[0]])
    hi = np.array([r.width[1], r.height[1], r.depth[1]])
    return float(np.exp(np.log(lo).mean())), float(np.exp(np.log(hi).mean()))


def sample_scale(model: ArticulatedModel, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Per-axis factors of an instance's resize.

    proportional (default): an overall size (geometric mean of the sides) log-uniform in the
    category's range, then each side stretched by a log-uniform factor in
    [sqrt(p0), sqrt(p1)], so every side ratio of the model changes by a factor within the
    configured ``proportion`` [p0, p1] -- a 2 m cabinet stays a tall cabinet. range: every
    side drawn independently from the category's per-side range. none: natural size."""
    if cfg.resize == "none":
        return np.ones(3)
    b = model.bounds()
    size = b[1] - b[0]
    if cfg.resize == "range":
        r = cfg.sizes[model.category]
        target = np.array([rng.uniform(*r.width), rng.uniform(*r.height), rng.uniform(*r.depth)])
        return target / size
    lo, hi = overall_size_range(cfg, model.category)
    overall = np.exp(rng.uniform(np.log(lo), np.log(hi)))
    k = overall / np.exp(np.log(size).mean())
    p0, p1 = cfg.proportion
    stretch = np.exp(rng.uniform(0.5 * np.log(p0), 0.5 * np.log(p1), 3))
    return k * stretch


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


class _Hull:
    """A part's convex hull at its state: vertices, bounds, volume, and a Delaunay for inside tests."""

    def __init__(self, points: np.ndarray):
        from scipy.spatial import ConvexHull, QhullError

        self.lo, self.hi = points.min(0), points.max(0)
        try:
            h = ConvexHull(points)
            self.vertices, self.volume = points[h.vertices], float(h.volume)
        except (QhullError, ValueError):
            self.vertices, self.volume = points, 0.0
        self._tri = None

    def contains(self, pts: np.ndarray) -> np.ndarray:
        from scipy.spatial import Delaunay

        if self._tri is None:
            self._tri = Delaunay(self.vertices)
        return self._tri.find_simplex(pts) >= 0


def hull_overlap(a: "_Hull", b: "_Hull", limit: float, n: int = 4000) -> float:
    """Share of the smaller hull's volume inside both hulls (Monte Carlo with a fixed seed, so
    the same geometry always gives the same answer); 0 without sampling when even the
    bounding boxes cannot overlap by ``limit``."""
    lo, hi = np.maximum(a.lo, b.lo), np.minimum(a.hi, b.hi)
    smaller = min(a.volume, b.volume)
    if np.any(hi <= lo) or smaller <= 0 or np.prod(hi - lo) <= limit * smaller:
        return 0.0
    pts = np.random.default_rng(0).uniform(lo, hi, (n, 3))
    return float((a.contains(pts) & b.contains(pts)).mean() * np.prod(hi - lo) / smaller)


def parts_collide(inst: InstanceSpec, limit: float) -> bool:
    """Whether two articulated parts overlap (convex hulls at their states) by more than
    ``limit`` of the smaller one: an open door through an open drawer. Two closed parts are
    not checked (the model is modelled closed)."""
    moving = [p for p in inst.parts if p.joint_type != "fixed"]
    hulls = [_Hull(p.points(None, 2000)) for p in moving]
    return any(hull_overlap(hulls[i], hulls[j], limit) > limit for i in range(len(moving))
               for j in range(i + 1, len(moving)) if moving[i].state > 0 or moving[j].state > 0)


def sample_instance(model: ArticulatedModel, rng: np.random.Generator, cfg: AugmentConfig,
                    log=None) -> InstanceSpec:
    """Random flip, resize (``sample_scale``), and articulation U(0, d_max); the states are
    drawn again while two articulated parts interpenetrate (counted in ``log.state_resamples``,
    a scene's SamplingLog), at most ``state_tries`` times, then every part closes."""
    flip = bool(rng.random() < cfg.flip_probability)
    scale = sample_scale(model, rng, cfg)
    inst = make_instance(model, flip, scale, cfg=cfg, rng=rng)
    if len(model.articulated) < 2:
        return inst
    for _ in range(cfg.state_tries):
        if not parts_collide(inst, cfg.max_part_overlap):
            return inst
        if log is not None:
            log.state_resamples += 1
        for p in inst.parts:  # the same draws make_instance makes, the geometry unchanged
            if p.state_max > 0:
                p.state = float(rng.uniform(0.0, p.state_max))
    for p in inst.parts:
        p.state = 0.0
    return inst
