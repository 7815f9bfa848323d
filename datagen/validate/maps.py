"""``validate --deep`` of a frame's optional maps (config ``maps``), each by a route other than the
one that wrote it:

- normal.exr (Cycles' normal pass) against normals of the depth map, on smooth regions: pixels
  whose forward- and backward-difference normals agree within 1 degree, on one surface id;
- npcs.exr (written from the part's current box) against the depth carried to the closed state by
  frame.json's joint and put in the part's closed box;
- naocs.exr (written from frame.json's labels) against the depth carried into the object frame
  by scene.json's instance pose and joint motion.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..export.maps import closing, to_box
from ..fileio import read_map_exr
from ..geometry import backproject, depth_normals
from ..layout import MAP_NAMES

NORMAL_MEDIAN_DEG = 2.0
NORMAL_NONE = 0.005  # the share of valid-depth pixels that may have no normal
COORD_MEDIAN_MM = 1.0
NPCS_RIM = 0.02  # slack on [-0.5, 0.5]^3 (normalized units) for points on the box's faces


@dataclass
class _Frame:
    """What the checks read of a frame: frame.json, its depth and part mask, K, its scene's SceneSpec."""

    meta: dict
    depth: np.ndarray
    part: np.ndarray
    K: np.ndarray
    spec: object


@dataclass(frozen=True)
class NormalAgreement:
    """Of a frame's pixels with both a depth-map normal and one in Cycles' pass, how many lie over
    ``NORMAL_OFF_DEG`` apart: silhouettes and creases, which the smooth-region check leaves out."""

    off: int
    pixels: int


NORMAL_OFF_DEG = 30.0


def check_maps(frame_dir: Path, meta: dict, depth: np.ndarray, part: np.ndarray, spec, rep,
               where: str) -> NormalAgreement | None:
    """Every map the frame has; ``spec``: its scene's SceneSpec, ``rep``: a _FrameReport. Returns
    the normal pass's agreement over every pixel (None without a readable normal.exr)."""
    fr = _Frame(meta, depth, part, np.asarray(meta["camera"]["K"], float), spec)
    agreement = None
    for name in MAP_NAMES:
        path = frame_dir / f"{name}.exr"
        if not path.exists():
            continue
        try:
            m = read_map_exr(path)
        except Exception as e:
            rep.fail(where, f"{name}.exr cannot be read ({e.__class__.__name__}: {e})")
            continue
        if m.shape != depth.shape + (3,) or not np.all(np.isfinite(m)):
            rep.fail(where, f"{name}.exr has shape {m.shape} or non-finite values, expected {depth.shape + (3,)}")
            continue
        if name == "normal":
            agreement = _normal(m, fr, rep, where)
        else:
            {"npcs": _npcs, "naocs": _naocs}[name](m, fr, rep, where)
    return agreement


def smooth_normals(depth: np.ndarray, K: np.ndarray, surface: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The depth map's normals (``geometry.depth_normals``), and where they are smooth: the pixel
    and its four neighbours hit one surface, and the forward- and backward-difference normals
    agree within 1 degree."""
    P = backproject(depth, K)
    c = P[1:-1, 1:-1]

    def unit(a, b):
        n = np.cross(a, b)
        return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)

    forward = unit(P[1:-1, 2:] - c, P[2:, 1:-1] - c)
    backward = unit(c - P[1:-1, :-2], c - P[:-2, 1:-1])
    s = surface
    same = np.all([s[1:-1, 1:-1] == x for x in (s[1:-1, 2:], s[1:-1, :-2], s[2:, 1:-1], s[:-2, 1:-1])], axis=0)
    normals = depth_normals(depth, K)
    mask = np.zeros(depth.shape, bool)
    mask[1:-1, 1:-1] = same & normals[1:-1, 1:-1].any(-1) & ((forward * backward).sum(-1) > np.cos(np.radians(1.0)))
    return normals, mask


def _normal(m, fr: _Frame, rep, where) -> NormalAgreement | None:
    depth, part, K = fr.depth, fr.part, fr.K
    hit = depth > 0
    length = np.linalg.norm(m, axis=-1)
    none = hit & (length == 0)  # Cycles' pass had no normal there (degenerate faces of real CAD)
    # half floats (layout.MAP_DTYPES) round each component by up to 2^-11 of it
    if np.any(np.abs(length[hit & ~none] - 1) > 2e-3) or np.any(m[~hit] != 0) or none.sum() > NORMAL_NONE * hit.sum():
        rep.fail(where, f"normal.exr: normals are not unit length where depth is valid (but for at most "
                        f"{NORMAL_NONE:.1%} without one), or not 0 elsewhere")
        return None
    nd, smooth = smooth_normals(depth, K, part.astype(np.int64))
    cos = np.clip((nd * m).sum(-1), -1, 1)
    both = hit & ~none & nd.any(-1)
    agreement = NormalAgreement(int((cos[both] < np.cos(np.radians(NORMAL_OFF_DEG))).sum()), int(both.sum()))
    if smooth.sum() < 50:
        return agreement
    med = float(np.median(np.degrees(np.arccos(cos[smooth]))))
    if med > NORMAL_MEDIAN_DEG:
        rep.fail(where, f"normal.exr differs from the depth map's normals by {med:.2f} deg (median on "
                        f"{int(smooth.sum())} smooth pixels, limit {NORMAL_MEDIAN_DEG})",
                 check="normal_median_deg", value=med, limit=NORMAL_MEDIAN_DEG)
    return agreement


def _coordinates(name: str, m, fr: _Frame, route, rep, where) -> None:
    """Each part's pixels against ``route(part_record, points) -> (expected values, metres a unit)``."""
    depth, part = fr.depth, fr.part
    X = backproject(depth, fr.K)
    errors, outside = [], 0
    for p in fr.meta["parts"]:
        sel = (part == p["id"]) & (depth > 0)
        if not sel.any():
            continue
        want, metres = route(p, X[sel])
        errors.append(np.linalg.norm((m[sel] - want) * metres, axis=-1))
        if name == "npcs":
            outside += int((np.abs(m[sel]) > 0.5 + NPCS_RIM).any(-1).sum())
    if np.any(m[part == 0] != 0):
        rep.fail(where, f"{name}.exr is not 0 off the parts")
    if outside:
        rep.fail(where, f"npcs.exr: {outside} part pixels lie outside [-0.5, 0.5]^3 (slack {NPCS_RIM})")
    if errors:
        med = float(np.median(np.concatenate(errors)) * 1000)
        if med > COORD_MEDIAN_MM:
            rep.fail(where, f"{name}.exr differs from the depth carried by the labels by {med:.3f} mm (median)",
                     check=f"{name}_median_mm", value=med, limit=COORD_MEDIAN_MM)


def _npcs(m, fr: _Frame, rep, where) -> None:
    def closed_box(p, X):
        return to_box(closing(X, p["joint"]), p["box_closed"]), np.asarray(p["box"]["size"], float)

    _coordinates("npcs", m, fr, closed_box, rep, where)


def _naocs(m, fr: _Frame, rep, where) -> None:
    world_from_camera = np.asarray(fr.meta["camera"]["world_from_camera"], float)
    by_id = {i.id: i for i in fr.spec.instances}
    frames = {}
    for inst in fr.spec.instances:
        lo = np.min([np.asarray(q.box_center) - np.asarray(q.box_size) / 2 for q in inst.parts], 0)
        hi = np.max([np.asarray(q.box_center) + np.asarray(q.box_size) / 2 for q in inst.parts], 0)
        object_from_camera = np.linalg.inv(inst.world_from_object()) @ world_from_camera
        frames[inst.id] = (object_from_camera, (lo + hi) / 2, float(np.linalg.norm(hi - lo)))

    def object_space(p, X):
        inst = by_id[p["instance"]]
        T, centre, diag = frames[p["instance"]]
        motion = next(q for q in inst.parts if q.index == p["index"]).motion()
        closed = np.linalg.inv(motion) @ T
        Xo = X @ closed[:3, :3].T + closed[:3, 3]
        return (Xo - centre) / diag, diag

    _coordinates("naocs", m, fr, object_space, rep, where)
