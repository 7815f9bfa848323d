"""Kinematics-aware part fusion (the paper's KPF appendix, Algorithms 1 and 2).

A proposal is a dict of numpy values: ``score`` (objectness 1 - p(not a part)), ``center``,
``rotation`` (3x3), ``size``, ``type`` (0 fixed, 1 revolute, 2 prismatic), ``type_prob`` (4),
``axis``, ``origin``, ``state``, ``state_max``, ``category_prob`` (10), ``shape`` (h),
``embed`` (z). Boxes are convex, and so is the hull of a part's trajectory: every overlap
here is the exact volume of the intersection of two convex polytopes.

- kIoU: IoU of the convex hulls of the 24 corners of the part's box at the closed, current
  and fully opened states (the joint moved by -state and by state_max - state).
- NMS: greedy by score with a box or kIoU overlap.
- PF-kIoU: clusters of proposals overlapping the cluster's fused proposal by kIoU above
  tau_kIoU, fused by objectness-weighted averages (rotations: the weighted mean matrix
  projected back onto SO(3), RoMa's special Procrustes), and the fused score scaled by the
  cluster size over T.
"""
from __future__ import annotations

import numpy as np
import roma
import torch
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError
from scipy.spatial.transform import Rotation

from datagen.io import box_corners

AVERAGED = ("center", "size", "axis", "origin", "state", "state_max", "type_prob", "category_prob", "shape", "embed",
            "score")


def part_corners(p: dict) -> np.ndarray:
    return box_corners(p["center"], p["rotation"], p["size"])


def moved(points: np.ndarray, p: dict, d: float) -> np.ndarray:
    """Points moved as the part's joint by d (from its current state)."""
    if p["type"] == 1:
        R = Rotation.from_rotvec(np.asarray(p["axis"]) / np.linalg.norm(p["axis"]) * d).as_matrix()
        return (points - p["origin"]) @ R.T + p["origin"]
    if p["type"] == 2:
        return points + d * np.asarray(p["axis"])
    return points


def trajectory_corners(p: dict) -> np.ndarray:
    """The 24 corners of the box at the closed, current and fully opened states."""
    c = part_corners(p)
    return np.concatenate([moved(c, p, -p["state"]), c, moved(c, p, p["state_max"] - p["state"])])


def hull(points: np.ndarray) -> ConvexHull | None:
    try:
        return ConvexHull(points)
    except (QhullError, ValueError):
        return None


def _interior_point(halfspaces: np.ndarray, candidates: np.ndarray) -> np.ndarray | None:
    """A point strictly inside all halfspaces (n.x + d <= 0): the mean of the candidates that
    lie inside (most overlapping pairs have corners in each other), else the centre of the
    largest inscribed ball (a linear program)."""
    def depth(x):
        return -(halfspaces[:, :3] @ x + halfspaces[:, 3]).max()

    inside = candidates[(candidates @ halfspaces[:, :3].T + halfspaces[:, 3]).max(1) <= 1e-9]
    if len(inside):
        x = inside.mean(0)
        if depth(x) > 1e-7:
            return x
    norms = np.linalg.norm(halfspaces[:, :3], axis=1)
    res = linprog(np.r_[0, 0, 0, -1.0], A_ub=np.c_[halfspaces[:, :3], norms], b_ub=-halfspaces[:, 3],
                  bounds=[(None, None)] * 3 + [(0, None)], method="highs")
    return res.x[:3] if res.success and res.x[3] > 1e-9 else None


def intersection_volume(a: ConvexHull, b: ConvexHull) -> float:
    """Volume of the intersection of two convex hulls (0 if they do not overlap)."""
    va, vb = a.points[a.vertices], b.points[b.vertices]
    # a face plane of one with all of the other outside it separates them
    if ((vb @ a.equations[:, :3].T + a.equations[:, 3]).min(0) > 0).any() or \
            ((va @ b.equations[:, :3].T + b.equations[:, 3]).min(0) > 0).any():
        return 0.0
    halfspaces = np.concatenate([a.equations, b.equations])
    x = _interior_point(halfspaces, np.concatenate([va, vb]))
    if x is None:
        return 0.0
    try:
        pts = HalfspaceIntersection(halfspaces, x).intersections
        return float(ConvexHull(pts).volume)
    except (QhullError, ValueError):
        return 0.0


def iou_bound(lo_a, hi_a, vol_a, lo_b, hi_b, vol_b):
    """An upper bound on the IoU of two convex bodies (arrays broadcast): their intersection lies in
    both and in the overlap of their bounding boxes, so it is at most the least of those volumes."""
    inter = np.minimum(np.minimum(np.clip(np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b), 0, None).prod(-1),
                                  vol_a), vol_b)
    return inter / np.maximum(vol_a + vol_b - inter, 1e-12)


def hull_iou(pa: np.ndarray, pb: np.ndarray, a: ConvexHull | None = None, b: ConvexHull | None = None,
             above: float | None = None) -> float:
    """IoU of the hulls of two point sets. With ``above``, a pair whose IoU cannot exceed it gets
    an upper bound (at most ``above``) instead of the exact value: a threshold test (NMS, fusion)
    decides the same and skips most exact intersections."""
    lo, hi = np.maximum(pa.min(0), pb.min(0)), np.minimum(pa.max(0), pb.max(0))
    if np.any(hi < lo):
        return 0.0  # their bounding boxes do not even touch
    a, b = a or hull(pa), b or hull(pb)
    if a is None or b is None:
        return 0.0
    if above is not None:
        bound = float(iou_bound(pa.min(0), pa.max(0), a.volume, pb.min(0), pb.max(0), b.volume))
        if bound <= above:
            return bound
    inter = intersection_volume(a, b)
    return inter / max(a.volume + b.volume - inter, 1e-12)


def _cached(p: dict, kind: str):
    """The proposal's box or trajectory corners and hull, computed once per proposal (the
    cache lives in the dict under a private key; ``fuse`` drops it with the geometry)."""
    key = f"_{kind}"
    if key not in p:
        pts = part_corners(p) if kind == "box" else trajectory_corners(p)
        p[key] = (pts, hull(pts))
    return p[key]


def box_iou(p: dict, q: dict, above: float | None = None) -> float:
    (pa, a), (pb, b) = _cached(p, "box"), _cached(q, "box")
    return 0.0 if a is None or b is None else hull_iou(pa, pb, a, b, above)


def kiou(p: dict, q: dict, above: float | None = None) -> float:
    (pa, a), (pb, b) = _cached(p, "traj"), _cached(q, "traj")
    return 0.0 if a is None or b is None else hull_iou(pa, pb, a, b, above)


def _extent(p: dict, kind: str) -> tuple[np.ndarray, np.ndarray, float]:
    """The bounding box (low, high corner) and hull volume of the proposal's box or trajectory (0
    for a flat one, whose overlaps are 0)."""
    key = f"_{kind}_extent"
    if key not in p:
        pts, h = _cached(p, kind)
        p[key] = (pts.min(0), pts.max(0), h.volume if h is not None else 0.0)
    return p[key]


def nms(props: list[dict], kind: str, threshold: float) -> list[dict]:
    """Greedy by score: a proposal is kept unless it overlaps a kept one by more than ``threshold``,
    by box IoU (``kind`` "box") or kIoU ("traj"). The bound of ``hull_iou`` is taken against every
    kept proposal at once, so the exact overlap is computed only where the bound exceeds it."""
    overlap = box_iou if kind == "box" else kiou
    keep: list[dict] = []
    lo, hi, vol = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    for p in sorted(props, key=lambda p: -p["score"]):
        plo, phi, pv = _extent(p, kind)
        bound = iou_bound(lo, hi, vol, plo, phi, pv)
        if any(overlap(p, keep[i], threshold) > threshold for i in np.nonzero(bound > threshold)[0]):
            continue
        keep.append(p)
        lo, hi, vol = np.vstack([lo, plo]), np.vstack([hi, phi]), np.append(vol, pv)
    return keep


def fuse(cluster: list[dict]) -> dict:
    """Objectness-weighted average of every parameter; the rotation projected onto SO(3)."""
    w = np.array([c["score"] for c in cluster], dtype=np.float64)
    w = w / w.sum() if w.sum() > 0 else np.full(len(w), 1 / len(w))
    out = {k: v for k, v in cluster[0].items() if not k.startswith("_")}
    for k in AVERAGED:
        out[k] = np.tensordot(w, np.stack([np.asarray(c[k], np.float64) for c in cluster]), 1)
    mean_R = np.tensordot(w, np.stack([np.asarray(c["rotation"]) for c in cluster]), 1)
    out["rotation"] = roma.special_procrustes(torch.as_tensor(mean_R)).numpy()
    out["axis"] = out["axis"] / max(np.linalg.norm(out["axis"]), 1e-12)
    out["type"] = int(np.argmax(out["type_prob"][:3]))
    out["state"], out["state_max"] = float(out["state"]), float(out["state_max"])
    out["score"] = float(out["score"])
    return out


def part_fusion(props: list[dict], T: float, tau_kiou: float, tau_scaled: float) -> list[dict]:
    """Algorithm 2 (PF-kIoU)."""
    fused, clusters = [], []
    for p in sorted(props, key=lambda p: -p["score"]):
        for n, f in enumerate(fused):
            if kiou(p, f, tau_kiou) > tau_kiou:
                clusters[n].append(p)
                fused[n] = fuse(clusters[n])
                break
        else:
            fused.append(dict(p))
            clusters.append([p])
    out = []
    for f, c in zip(fused, clusters):
        f = dict(f, score=float(f["score"] * len(c) / T))
        if f["score"] > tau_scaled:
            out.append(f)
    return out


def same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(np.allclose(x["center"], y["center"]) and x["score"] == y["score"]
                                    for x, y in zip(a, b))


def kinematics_aware_fusion(runs: list[list[dict]], cfg) -> list[dict]:
    """Algorithm 1 after the inference runs: per run box NMS, objectness threshold, kIoU NMS;
    then PF-kIoU until nothing changes or ``fusion_rounds`` times; the final threshold."""
    gathered = []
    for props in runs:
        # thresholding first gives the same result as after NMS (a proposal is only ever
        # suppressed by a higher-scored one) and leaves NMS far fewer pairs
        props = [p for p in props if p["score"] > cfg.objectness_threshold]
        props = nms(props, "box", cfg.iou_threshold)
        gathered += nms(props, "traj", cfg.iou_threshold)
    X, T = gathered, float(len(runs))
    for _ in range(cfg.fusion_rounds):
        new = part_fusion(X, T, cfg.kiou_threshold, cfg.scaled_threshold)
        T = 1.0
        if same(new, X):
            break
        X = new
    return [p for p in X if p["score"] > cfg.objectness_threshold]


def group_instances(parts: list[dict], tau_z: float) -> list[int]:
    """Instance index per part: a part joins the first group (by score) all of whose members'
    embeddings lie within tau_z of its own, else opens a new one."""
    groups: list[list[int]] = []
    out = [0] * len(parts)
    for i in sorted(range(len(parts)), key=lambda i: -parts[i]["score"]):
        z = np.asarray(parts[i]["embed"])
        for g, members in enumerate(groups):
            if all(np.linalg.norm(z - np.asarray(parts[j]["embed"])) < tau_z for j in members):
                members.append(i)
                out[i] = g
                break
        else:
            groups.append([i])
            out[i] = len(groups) - 1
    return out
