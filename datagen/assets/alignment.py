"""Which way a model faces, read off its articulated parts, and the yaw that turns it to +z.

The paper's models stand up along +y and face +z. Each articulated part votes for a front
direction (horizontal, in the object frame), weighted by its size:

- a part that moves horizontally when it opens (a side door swinging out, a drawer sliding,
  a bottom-hinged oven door falling forward) moves toward the front;
- a lid (a horizontal panel on a horizontal hinge that rises as it opens) has its free edge at
  the front: the vote is the direction from its hinge to its centre.

The votes' weighted sum gives an angle, snapped to the nearest quarter turn (models are
modelled axis-aligned). The result is ``ambiguous`` -- listed for review, not applied -- when
the votes disagree (their resultant is under ``min_agreement`` of their total) or the angle is
more than ``max_residual_deg`` off a quarter turn; ``no_votes`` when no part moves sideways.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..geometry import foot_on_line, joint_motion, transform_points
from .model import ArticulatedModel, mesh_points


@dataclass
class Front:
    yaw_deg: float  # turn about +y that brings the front to +z (0 when not applied)
    status: str  # ok | ambiguous | no_votes
    angle_deg: float = 0.0  # where the front points now: 0 = +z, 90 = +x
    agreement: float = 0.0  # |resultant| / sum of vote weights
    votes: list = field(default_factory=list)  # (part name, angle in degrees, weight)

    def to_json(self) -> dict:
        return {"yaw_deg": self.yaw_deg, "status": self.status, "angle_deg": round(self.angle_deg, 2),
                "agreement": round(self.agreement, 3), "votes": [[n, round(a, 1), round(w, 4)] for n, a, w in self.votes]}


def _points(part, max_points: int = 3000) -> np.ndarray:
    return mesh_points(((v.mesh, v.object_from_mesh) for v in part.visuals), max_points)


def part_vote(part, body_mid_y: float) -> tuple[np.ndarray, float] | None:
    """(horizontal unit front direction, weight) of one articulated part, or None."""
    pts = _points(part)
    c0 = pts.mean(0)
    lo, hi = pts.min(0), pts.max(0)
    size = hi - lo
    j = part.joint
    step = min(0.3, 0.5 * j.range) if j.type == "revolute" else 0.2 * j.range
    if step <= 0:
        return None
    c1 = transform_points(joint_motion(j.type, j.axis, j.origin, step), c0[None])[0]
    m = c1 - c0
    lid = (j.type == "revolute" and abs(j.axis[1]) < 0.5 and m[1] > 0 and np.argmin(size) == 1
           and c0[1] > body_mid_y)
    v = c0 - foot_on_line(c0, j.origin, j.axis) if lid else m
    h = np.array([v[0], v[2]])
    n = np.linalg.norm(h)
    if n < 1e-6 * max(1.0, np.linalg.norm(v)) or n < 1e-9:
        return None
    return h / n, float(size[0] * size[1] + size[1] * size[2] + size[0] * size[2])


def detect_front(model: ArticulatedModel, min_agreement: float = 0.6, max_residual_deg: float = 25.0) -> Front:
    body = model.parts[0].bounds()
    mid_y = float(body.mean(0)[1])
    votes, total, acc = [], 0.0, np.zeros(2)
    for p in model.articulated:
        v = part_vote(p, mid_y)
        if v is None:
            continue
        d, w = v
        votes.append((p.name, float(np.degrees(np.arctan2(d[0], d[1]))), w))
        acc += w * d
        total += w
    if not votes:
        return Front(0.0, "no_votes")
    agreement = float(np.linalg.norm(acc) / total)
    angle = float(np.degrees(np.arctan2(acc[0], acc[1])))
    snapped = 90.0 * round(angle / 90.0)
    if agreement < min_agreement or abs(angle - snapped) > max_residual_deg:
        return Front(0.0, "ambiguous", angle, agreement, votes)
    yaw = -snapped if abs(snapped) != 180 else 180.0
    return Front(float(yaw) + 0.0, "ok", angle, agreement, votes)
