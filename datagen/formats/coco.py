"""``datagen export coco``: instance and part masks as COCO (pycocotools, detectron2, mmdet read it).

Per split and level, ``OUT/instances_<split>.json`` (the ten object categories) and
``OUT/parts_<split>.json`` (part categories ``base``, ``revolute``, ``prismatic``; the object
category stays with each part as ``object_category``). Images: ``file_name``, the frame's
``rgb.png`` relative to the dataset folder, ``width``, ``height``, and the extra keys
``depth_file_name`` (``depth.exr``), ``K`` (OpenCV's pixel convention), ``world_from_camera``
and ``frame``. Annotations: one per instance or part with at least one pixel, its pixels of
``instance.png`` / ``part.png`` as compressed RLE, ``bbox`` ([x, y, w, h], of the mask) and
``area`` (its pixels), ``iscrowd`` 0; instances the generator ignored (occluded or truncated)
get ``iscrowd`` 1, which COCO evaluation neither rewards nor penalizes (``ignored="crowd"``),
or are left out (``ignored="omit"``). Splits: ``train`` and ``val`` (the lists), ``trainval``,
``test``. docs/EXPORT.md has every key.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..categories import CATEGORIES
from ..fileio import write_json
from ..io import Dataset, Frame

LEVELS = {"instance": "instances", "part": "parts"}
PART_CATEGORIES = ("base", "revolute", "prismatic")
PART_CATEGORY_OF_JOINT = {"fixed": "base", "revolute": "revolute", "prismatic": "prismatic"}


def rle(mask: np.ndarray) -> dict:
    """COCO's compressed run-length encoding of a (H, W) bool mask, counts as text (JSON)."""
    from pycocotools import mask as mask_util

    r = mask_util.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(x) for x in r["size"]], "counts": r["counts"].decode("ascii")}


def mask_annotation(mask: np.ndarray, **keys) -> dict:
    """segmentation, bbox and area of a mask (pycocotools' own, so they agree with its readers)."""
    from pycocotools import mask as mask_util

    seg = rle(mask)
    coded = {"size": seg["size"], "counts": seg["counts"].encode("ascii")}
    return {"segmentation": seg, "bbox": [float(x) for x in mask_util.toBbox(coded)],
            "area": float(mask_util.area(coded)), **keys}


def image_record(frame: Frame, image_id: int, root: Path) -> dict:
    ref = frame.ref
    rel = ref.path.relative_to(root)
    return {"id": image_id, "file_name": (rel / "rgb.png").as_posix(), "width": int(frame.rgb.shape[1]),
            "height": int(frame.rgb.shape[0]), "depth_file_name": (rel / "depth.exr").as_posix(),
            "K": frame.K.tolist(), "world_from_camera": frame.world_from_camera.tolist(),
            "frame": f"{ref.split}/{ref.scene}/{ref.frame}"}


def frame_annotations(frame: Frame, level: str, ignored: str) -> list[dict]:
    """This frame's annotations of one level, without ids."""
    inst = {i.id: i for i in frame.instances}
    out = []
    if level == "instance":
        for i in frame.instances:
            m = frame.instance == i.id
            if m.any() and not (i.ignored and ignored == "omit"):
                out.append(mask_annotation(m, category_id=CATEGORIES.index(i.category) + 1, iscrowd=int(i.ignored),
                                           instance_id=i.id))
        return out
    for p in frame.parts:
        m = frame.part == p.id
        owner = inst[p.instance]
        if m.any() and not (owner.ignored and ignored == "omit"):
            cat = PART_CATEGORY_OF_JOINT[p.joint.type]
            out.append(mask_annotation(m, category_id=PART_CATEGORIES.index(cat) + 1, iscrowd=int(owner.ignored),
                                       object_category=owner.category, instance_id=p.instance, part_id=p.id,
                                       part_name=p.name))
    return out


def categories(level: str) -> list[dict]:
    names = CATEGORIES if level == "instance" else PART_CATEGORIES
    sup = "object" if level == "instance" else "part"
    return [{"id": k + 1, "name": n, "supercategory": sup} for k, n in enumerate(names)]


def export_coco(data: str | Path, out: str | Path, splits=("train", "val", "test"), levels=("instance", "part"),
                ignored: str = "crowd") -> list[Path]:
    """Write one COCO file per split and level into ``out``; returns them (empty splits skipped)."""
    root, out = Path(data), Path(out)
    ds = Dataset(root)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for split in splits:
        refs = ds.frames(split)
        if not refs:
            continue
        files = {lv: {"info": {"description": f"datagen {root.name} {split}", "version": ds.info.get("format", "")},
                      "images": [], "annotations": [], "categories": categories(lv)} for lv in levels}
        for k, ref in enumerate(refs, start=1):
            frame = ds.load(ref)
            image = image_record(frame, k, root)
            for lv in levels:
                files[lv]["images"].append(image)
                for a in frame_annotations(frame, lv, ignored):
                    files[lv]["annotations"].append({"id": len(files[lv]["annotations"]) + 1, "image_id": k, **a})
        for lv, content in files.items():
            path = out / f"{LEVELS[lv]}_{split}.json"
            write_json(path, content)
            written.append(path)
    return written
