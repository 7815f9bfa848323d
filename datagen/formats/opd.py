"""``datagen export opd``: the dataset in the layout OPD (Jiang et al. 2022) trains on, so the
paper's kinematics baseline (OPDRCNN-C, RGBD) reads it as it is.

Written from OPD's own loader (``motlib/data/motion_data.py::load_motion_json``, which keeps the
image keys ``camera``, ``depth_file_name`` and ``label`` and the annotation key ``motion``) and
mapper (``motion_dataset_mapper.py``, which reads the RGB images from ``<dir>.h5`` and the depth
from ``depth.h5``, takes the integer before the first ``-`` of a file name as its model, drops
``iscrowd`` annotations and reads ``motion``'s ``type``, ``current_origin`` and ``current_axis``):

    OUT/annotations/MotionNet_{train,valid,test}.json   COCO + OPD's keys
    OUT/{train,valid,test}.h5    <dir>_images (N, H, W, 3) uint8, <dir>_filenames
    OUT/depth.h5                 depth_images (N, H, W, 1) float32 millimetres, depth_filenames
    OUT/urdf-attr.json           {model: {"diameter": metres}} (OPD's --model_attr_path)
    OUT/image_states.json        {image: {partId: {"close", "value"}}} (OPD's MODEL.IMAGESTATEPATH)

Our train.txt / val.txt / test frames become OPD's train / valid / test. OPD's synthetic camera
frame is OpenGL's (x right, y up, looking down -z: its ``camera_to_image`` divides by -z and
flips y), ours OpenCV's: a point or axis goes over as ``OPENGL_FROM_OPENCV @ v`` (y and z
negated). ``camera.extrinsic.matrix`` is camera-to-world, column-major (OPD reshapes it to 4x4,
transposes, and inverts it for world-to-camera); ``camera.intrinsic.matrix`` our K, column-major
(OPD reads it with ``order="F"``). Only articulated parts are annotated (OPD detects openable
parts): category drawer (prismatic), door (revolute), lid (revolute parts named lid). Each
frame is one OPD "model" (``<n>-<split>-<scene>-<frame>.png``): its diameter, the largest box
diagonal among the frame's instances, scales OPD's origin error.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..fileio import write_json
from ..io import Dataset, Frame, box_corners
from .coco import mask_annotation

OPENGL_FROM_OPENCV = np.diag([1.0, -1.0, -1.0])
SPLITS = {"train": "train", "val": "valid", "test": "test"}  # our frame list -> OPD's folder
OPD_CATEGORIES = [{"id": 1, "name": "drawer", "supercategory": "Container_parts"},
                  {"id": 2, "name": "door", "supercategory": "Container_parts"},
                  {"id": 3, "name": "lid", "supercategory": "Container_parts"}]
MOTION_TYPE = {"revolute": "rotation", "prismatic": "translation"}
CLOSED = 1e-6  # a state below this is "close" in image_states.json


def to_opd(v) -> list:
    """A point or direction of our (OpenCV) camera frame in OPD's (OpenGL) one."""
    return (OPENGL_FROM_OPENCV @ np.asarray(v, float)).tolist()


def opd_extrinsic(world_from_camera: np.ndarray) -> list:
    """OPD's camera.extrinsic.matrix: world from its OpenGL camera, column-major."""
    gl = np.eye(4)
    gl[:3, :3] = OPENGL_FROM_OPENCV
    return (np.asarray(world_from_camera) @ gl).T.flatten().tolist()


def part_category(name: str, joint_type: str) -> int:
    if joint_type == "prismatic":
        return 1
    return 3 if "lid" in name else 2


def frame_diameter(frame: Frame) -> float:
    """The largest diagonal of an instance's axis-aligned box (of its parts' closed boxes), metres."""
    best = 0.0
    for inst in frame.instances:
        corners = np.concatenate([box_corners(p.box_closed.center, p.box_closed.rotation, p.box_closed.size)
                                  for p in frame.parts if p.instance == inst.id] or [np.zeros((1, 3))])
        best = max(best, float(np.linalg.norm(corners.max(0) - corners.min(0))))
    return best


def motion(p) -> dict:
    j = p.joint
    axis = j.axis / np.linalg.norm(j.axis)
    origin = j.origin if j.type == "revolute" else p.box.center
    return {"partId": str(p.id), "label": p.name, "type": MOTION_TYPE[j.type], "current_origin": to_opd(origin),
            "current_axis": to_opd(axis), "current_state": float(j.state), "rangeMin": 0.0,
            "rangeMax": float(j.state_max)}


def frame_record(frame: Frame, n: int) -> tuple[dict, list[dict], dict]:
    """OPD's image entry, its annotations (without ids) and its image_states entry."""
    inst = {i.id: i for i in frame.instances}
    name = f"{n}-{frame.ref.split}-{frame.ref.scene}-{frame.ref.frame}"
    largest = max(frame.instances, key=lambda i: int((frame.instance == i.id).sum()))
    image = {"id": n, "file_name": f"{name}.png", "width": int(frame.rgb.shape[1]), "height": int(frame.rgb.shape[0]),
             "depth_file_name": f"{name}_d.png", "label": largest.category,
             "camera": {"intrinsic": {"matrix": frame.K.T.flatten().tolist()},
                        "extrinsic": {"matrix": opd_extrinsic(frame.world_from_camera)}}}
    annotations, states = [], {}
    for p in frame.parts:
        m = frame.part == p.id
        if p.joint.type not in MOTION_TYPE or not m.any():
            continue
        annotations.append(mask_annotation(m, image_id=n, category_id=part_category(p.name, p.joint.type),
                                           iscrowd=int(inst[p.instance].ignored), motion=motion(p)))
        states[str(p.id)] = {"close": bool(p.joint.state < CLOSED), "value": float(p.joint.state)}
    return image, annotations, {name: states}


class _H5Images:
    """One split's image store, filled frame by frame (gzip, a chunk per image)."""

    def __init__(self, path: Path, key: str, count: int, shape: tuple, dtype):
        import h5py

        self.tmp, self.path = path.with_name(f".{path.name}.tmp{os.getpid()}"), path
        self.file = h5py.File(self.tmp, "w")
        self.images = self.file.create_dataset(f"{key}_images", shape=(count, *shape), dtype=dtype,
                                               chunks=(1, *shape) if count else None,
                                               compression="gzip" if count else None, shuffle=bool(count))
        self.names = self.file.create_dataset(f"{key}_filenames", shape=(count,), dtype=h5py.string_dtype("utf-8"))
        self.k = 0

    def add(self, image: np.ndarray, name: str) -> None:
        self.images[self.k], self.names[self.k] = image, name
        self.k += 1

    def close(self) -> None:
        self.file.close()
        os.replace(self.tmp, self.path)


def export_opd(data: str | Path, out: str | Path) -> list[Path]:
    root, out = Path(data), Path(out)
    ds = Dataset(root)
    lists = {ours: ds.frames(ours) for ours in SPLITS}
    total = sum(len(v) for v in lists.values())
    if not total:
        raise FileNotFoundError(f"{root}: no frames in train.txt, val.txt or test/")
    (out / "annotations").mkdir(parents=True, exist_ok=True)
    first = ds.load(next(refs[0] for refs in lists.values() if refs))
    H, W = first.depth.shape
    depth = _H5Images(out / "depth.h5", "depth", total, (H, W, 1), np.float32)
    attrs, states, written, n = {}, {}, [], 0
    for ours, theirs in SPLITS.items():
        refs = lists[ours]
        rgb = _H5Images(out / f"{theirs}.h5", theirs, len(refs), (H, W, 3), np.uint8)
        coco = {"info": {"description": f"datagen {root.name} for OPD", "version": "1"}, "images": [],
                "annotations": [], "categories": OPD_CATEGORIES}
        for ref in refs:
            n += 1
            frame = ds.load(ref)
            image, annotations, state = frame_record(frame, n)
            coco["images"].append(image)
            coco["annotations"] += [{"id": len(coco["annotations"]) + k + 1, **a} for k, a in enumerate(annotations)]
            states.update(state)
            attrs[str(n)] = {"diameter": frame_diameter(frame)}
            rgb.add(frame.rgb, image["file_name"])
            depth.add((frame.depth * 1000.0)[..., None].astype(np.float32), image["depth_file_name"])
        rgb.close()
        path = out / "annotations" / f"MotionNet_{theirs}.json"
        write_json(path, coco)
        written += [path, rgb.path]
    depth.close()
    write_json(out / "urdf-attr.json", attrs)
    write_json(out / "image_states.json", states)
    return written + [depth.path, out / "urdf-attr.json", out / "image_states.json"]
