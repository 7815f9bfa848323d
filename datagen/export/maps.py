"""Per-pixel coordinate maps of a frame, from its depth, part mask and labels (docs/FORMAT.md).

- NPCS: each part pixel's surface point in its part's normalized box space,
  ``x_n = (R diag(s))^-1 (X - c)`` with the part's current box, so [-0.5, 0.5]^3.
- NAOCS (ANCSH's normalized articulated object coordinate space): each instance pixel's point
  carried back to the closed state by its part's joint, in the object frame (x right, y up, z
  front), centred on the closed object's bounding box and divided by its diagonal.

Both are 0 where no part is seen. The labels are frame.json's records (camera frame).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import backproject


def closing(point: np.ndarray, joint: dict) -> np.ndarray:
    """Points (N x 3, camera frame) of a part moved from its current state to the closed one:
    the inverse of frame.json's joint motion."""
    if joint["type"] == "revolute":
        axis, origin = np.asarray(joint["axis"], float), np.asarray(joint["origin"], float)
        R = Rotation.from_rotvec(-joint["state"] * axis / np.linalg.norm(axis)).as_matrix()
        return (point - origin) @ R.T + origin
    if joint["type"] == "prismatic":
        return point - joint["state"] * np.asarray(joint["axis"], float)
    return point


def to_box(point: np.ndarray, box: dict) -> np.ndarray:
    """Points in a box's normalized space: (R diag(s))^-1 (X - c)."""
    R, c, s = (np.asarray(box[k], float) for k in ("rotation", "center", "size"))
    return (point - c) @ R / s


def object_extent(parts: list[dict]) -> tuple[np.ndarray, np.ndarray, float]:
    """The closed object's frame in the camera (camera_from_object rotation, the bounding box
    centre of its parts' closed boxes, camera frame) and the box's diagonal: NAOCS's frame.
    Closed boxes are axis-aligned in the object frame, so each one's rotation is the object's."""
    R = np.asarray(parts[0]["box_closed"]["rotation"], float)
    corners = []
    for p in parts:
        b = p["box_closed"]
        c, s = np.asarray(b["center"], float) @ R, np.asarray(b["size"], float)
        corners += [c - s / 2, c + s / 2]
    lo, hi = np.min(corners, 0), np.max(corners, 0)
    return R, R @ ((lo + hi) / 2), float(np.linalg.norm(hi - lo))


def coordinate_maps(depth: np.ndarray, K: np.ndarray, part: np.ndarray, record: dict,
                    names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """``npcs`` and ``naocs`` (HxWx3 float32) of the frame, those of ``names``."""
    wanted = [n for n in ("npcs", "naocs") if n in names]
    out = {n: np.zeros(depth.shape + (3,), np.float32) for n in wanted}
    if not wanted:
        return out
    X = backproject(depth, K)
    by_instance: dict[int, list[dict]] = {}
    for p in record["parts"]:
        by_instance.setdefault(p["instance"], []).append(p)
    for parts in by_instance.values():
        R, centre, diag = object_extent(parts)
        for p in parts:
            sel = (part == p["id"]) & (depth > 0)
            if not sel.any():
                continue
            if "npcs" in out:
                out["npcs"][sel] = to_box(X[sel], p["box"])
            if "naocs" in out:
                out["naocs"][sel] = (closing(X[sel], p["joint"]) - centre) @ R / diag
    return out
