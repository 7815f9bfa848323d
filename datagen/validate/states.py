"""Deep checks of a scene's joint states (config states), each by a route the generator does not take.

- scene.json's ``from_previous`` transforms carry every part's box of one state's frame onto the
  same camera's next-state box (frame.json, computed from the joints by another path), within 1e-5.
- flow.exr's scene flow equals the motion of each pixel's part given by its two frame.json boxes
  (box pose at k + 1 times the inverse at k: not the transforms the flow was made from), within
  0.1 mm median, 0 on pixels whose part does not move; its optical flow is the projection of the
  carried point.
- Carried and projected into the next frame, the moving parts' pixels that flow_visible.png calls
  visible land on that frame's depth within 2 mm (median; inverse depth interpolated bilinearly
  between four pixels of the same part that lie on a plane, where it is exact).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..export.flow import FLOW_CHANNELS, carried_points, interpolate_depth, project
from ..fileio import read_exr, read_png
from ..layout import FLOW_FILE, FLOW_VISIBLE_FILE, frame_name

LANDING_MM = 2.0
FLOW_MM = 0.1
BOX_TOL = 1e-5
PLANAR = 1e-3  # a 2x2 patch of inverse depth is planar within this share


def box_pose(box: dict) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(box["rotation"]), np.asarray(box["center"])
    return T


def check_states(scene_dir: Path, spec, frames: dict[str, dict], report) -> None:
    """Every frame of a state with a next one (``frames``: frame name -> the check's frame dict
    with meta, depth, part) against its successor: transforms, flow, landing. ``report(name)``
    gives the reporter of frame ``name``."""
    for k, st in enumerate(spec.states):
        for cam in spec.cameras:
            a, b = frames.get(frame_name(cam.id, k)), frames.get(frame_name(cam.id, k + 1))
            if a is None or b is None:
                continue
            where, rep = f"{scene_dir}/{a['meta']['frame']}", report(a["meta"]["frame"])
            _transforms(a["meta"], b["meta"], st.from_previous, rep, where)
            _flow(scene_dir / a["meta"]["frame"], a, b, rep, where)


def _camera_motions(a: dict, b: dict) -> dict[int, np.ndarray]:
    """Each part's camera-frame motion from frame a to frame b, from their boxes."""
    nxt = {p["id"]: box_pose(p["box"]) for p in b["parts"]}
    return {p["id"]: nxt[p["id"]] @ np.linalg.inv(box_pose(p["box"])) for p in a["parts"] if p["id"] in nxt}


def _transforms(a: dict, b: dict, from_previous: dict, rep, where: str) -> None:
    W = np.asarray(a["camera"]["world_from_camera"])
    boxes = _camera_motions(a, b)
    for pid, T in from_previous.items():
        if pid not in boxes:
            continue
        C = np.linalg.inv(W) @ np.asarray(T) @ W
        err = np.abs(C - boxes[pid]).max()
        if err > BOX_TOL:
            rep.fail(where, f"part {pid}: scene.json's transform to the next state carries its box {err:.2e} off the "
                            f"next state's box", check="state_transform", value=float(err), limit=BOX_TOL)
            return


def _flow(frame_dir: Path, a: dict, b: dict, rep, where: str) -> None:
    if not (frame_dir / FLOW_FILE).is_file() or not (frame_dir / FLOW_VISIBLE_FILE).is_file():
        rep.fail(where, f"{FLOW_FILE} or {FLOW_VISIBLE_FILE} is missing (a frame with a next state)")
        return
    ch = read_exr(frame_dir / FLOW_FILE)
    if any(c not in ch for c in FLOW_CHANNELS):
        rep.fail(where, f"{FLOW_FILE}: channels {sorted(ch)}, expected {list(FLOW_CHANNELS)}")
        return
    scene = np.stack([ch[c] for c in "XYZ"], -1).astype(np.float64)
    optical = np.stack([ch[c] for c in "UV"], -1).astype(np.float64)
    visible = read_png(frame_dir / FLOW_VISIBLE_FILE) > 0
    meta, depth, part = a["meta"], a["depth"], a["part"]
    K = np.asarray(meta["camera"]["K"], dtype=np.float64)
    # the boxes' motions, given in the camera frame: pass the identity as world_from_camera
    pts, want = carried_points(depth, part, K, np.eye(4), _camera_motions(meta, b["meta"]))
    valid = depth > 0
    # over the pixels that move or are said to: the still room would hide a wrong moving part
    moves = valid & ((np.linalg.norm(want - pts, axis=-1) > 1e-9) | np.any(scene != 0, axis=-1))
    err = np.linalg.norm(pts + scene - want, axis=-1)[moves]
    med = float(np.median(err) * 1000) if err.size else 0.0
    if med > FLOW_MM or np.any(scene[~valid] != 0) or np.any(visible & ~valid):
        rep.fail(where, f"{FLOW_FILE}: scene flow differs from the parts' box motions by {med:.3f} mm (median), or "
                        "is set where there is no depth", check="scene_flow_mm", value=med, limit=FLOW_MM)
        return
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W]
    uv = project(pts + scene, K)
    off = np.abs(uv - np.stack([u, v], -1) - optical)[valid]
    if off.size and float(np.median(off)) > 1e-3:
        rep.fail(where, f"{FLOW_FILE}: optical flow is not the projection of the carried point "
                        f"({float(np.median(off)):.4f} px median)")
    moving = valid & visible & (np.linalg.norm(scene, axis=-1) > 1e-6)
    landed = _landing_mm(pts + scene, uv, moving, part, b["depth"], b["part"])
    if landed is not None and landed > LANDING_MM:
        rep.fail(where, f"moving pixels carried by their flow land {landed:.2f} mm off the next state's depth "
                        f"(median where {FLOW_VISIBLE_FILE} says visible)", check="flow_landing_mm",
                 value=landed, limit=LANDING_MM)


def _landing_mm(points, uv, mask, part, depth_next, part_next) -> float | None:
    """Median |z - next depth| at the carried points' projections (inverse depth bilinear among
    four pixels of the point's own part that lie on a plane), over ``mask``; None where no pixel
    qualifies."""
    H, W = depth_next.shape
    x, y = uv[..., 0][mask], uv[..., 1][mask]
    ok = (np.floor(x) >= 0) & (np.floor(y) >= 0) & (np.floor(x) + 1 < W) & (np.floor(y) + 1 < H)
    at = interpolate_depth(depth_next, part_next, np.stack([x[ok], y[ok]], -1), part[mask][ok])
    # on a plane the four pixels' cross term vanishes (an edge or a corner of the part between them
    # does not: left out, as the normals' check leaves out edges)
    good = at.same & (at.cross <= PLANAR)
    if not good.any():
        return None
    return float(np.median(np.abs(at.z[good] - points[..., 2][mask][ok][good])) * 1000)
