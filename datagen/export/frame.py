"""``frame.json``: camera, instances and parts of one frame, in the camera frame.

Boxes: the part's closed-state axis-aligned box in the instance's object frame, carried
by the instance pose (``box_closed``) and additionally by the joint motion (``box``).
Joint axis and origin are rotated and moved the same way; a revolute origin is the foot
of the perpendicular from the part centre on the axis, a prismatic origin the closed
box centre. States are in radians (revolute) or metres (prismatic).
"""
from __future__ import annotations

import numpy as np

from .. import __version__
from ..fileio import DEPTH_CHANNEL
from ..articulation.instance import InstanceSpec, PartSpec
from ..scene.spec import CameraSpec, SceneSpec
from ..visibility.raycast import Visibility

FRAME_FORMAT = "datagen-frame/2"  # 2: OpenCV pixel centres in K, depth channel Y


NOT_SEEN = Visibility(0.0, 1.0, ignored=True)  # an instance a camera has no numbers for


def _r(x, nd=9):
    return np.round(np.asarray(x, dtype=np.float64), nd).tolist()


def part_record(inst: InstanceSpec, part: PartSpec, camera_from_world: np.ndarray, part_id: int) -> dict:
    W = camera_from_world @ inst.world_from_object()
    M = part.motion()
    c = np.asarray(part.box_center)
    closed_center = W[:3, :3] @ c + W[:3, 3]
    cur = W @ M
    center = cur[:3, :3] @ c + cur[:3, 3]
    joint = {"type": part.joint_type, "state": float(part.state), "state_max": float(part.state_max)}
    if part.joint_type == "fixed":
        joint.update(axis=[0.0, 0.0, 0.0], origin=_r(center))
    else:
        joint.update(axis=_r(W[:3, :3] @ np.asarray(part.axis)),
                     origin=_r(W[:3, :3] @ np.asarray(part.origin) + W[:3, 3]))
    return {
        "id": part_id,
        "instance": inst.id,
        "name": part.name,
        "index": part.index,
        "box": {"center": _r(center), "rotation": _r(cur[:3, :3], 12), "size": _r(part.box_size)},
        "box_closed": {"center": _r(closed_center), "rotation": _r(W[:3, :3], 12), "size": _r(part.box_size)},
        "joint": joint,
        "asset": f"{inst.asset}/parts/{part.index}",
    }


def frame_record(spec: SceneSpec, cam: CameraSpec, part_mask: np.ndarray) -> dict:
    """The frame's labels; pixel counts come from the rendered part mask."""
    world_from_camera = np.asarray(cam.world_from_camera)
    camera_from_world = np.linalg.inv(world_from_camera)
    ids = spec.part_ids()
    counts = np.bincount(part_mask.ravel(), minlength=max(ids.values(), default=0) + 1)
    instances, parts = [], []
    for inst in spec.instances:
        vis = cam.visibility.get(inst.id, NOT_SEEN)
        pids = [ids[(inst.id, p.index)] for p in inst.parts]
        instances.append({
            "id": inst.id,
            "category": inst.category,
            "asset": inst.asset,
            "model": inst.model_id,
            "flip": inst.flip,
            "scale": _r(inst.scale),
            "visible_fraction": round(float(vis.visible_fraction), 6),
            "truncated_fraction": round(float(vis.truncated_fraction), 6),
            "ignored": bool(vis.ignored),
            "parts": pids,
            "pixels": int(sum(counts[p] for p in pids)),
        })
        for p in inst.parts:
            rec = part_record(inst, p, camera_from_world, ids[(inst.id, p.index)])
            rec["pixels"] = int(counts[rec["id"]])
            rec["ignored"] = instances[-1]["ignored"]
            parts.append(rec)
    return {
        "format": FRAME_FORMAT,
        "generator": __version__,
        "split": spec.split,
        "scene": spec.scene_id,
        "frame": cam.id,
        "seed": cam.seed,
        "camera": {"K": _r(cam.K), "width": cam.width, "height": cam.height,
                   "world_from_camera": _r(world_from_camera, 12)},
        "depth": {"file": "depth.exr", "channel": DEPTH_CHANNEL, "kind": "z", "unit": "m", "invalid": 0.0},
        "instances": instances,
        "parts": parts,
    }


def instance_mask(spec: SceneSpec, part_mask: np.ndarray) -> np.ndarray:
    ids = spec.part_ids()
    lut = np.zeros(max(ids.values(), default=0) + 1, dtype=np.uint8)
    for (iid, _), pid in ids.items():
        lut[pid] = iid
    return lut[np.clip(part_mask, 0, len(lut) - 1)]
