"""``predict --vis``: predicted boxes, joint axes and instance groups over the RGB beside the
ground truth, and a GLB of the predicted part meshes (camera frame)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from datagen.io import BOX_EDGES, box_corners


def _colour(k: int) -> tuple[int, int, int]:
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((k * 0.61803398875) % 1.0, 0.85, 0.95)
    return int(255 * r), int(255 * g), int(255 * b)


def _project(K, pts):
    z = pts[:, 2]
    return (pts @ K.T)[:, :2] / np.maximum(z, 1e-6)[:, None], z > 1e-3


def _draw(img, K, boxes, scale: int):
    from PIL import ImageDraw

    draw = ImageDraw.Draw(img)
    for c, R, s, group, axis_from, axis in boxes:
        corners = box_corners(c, R, s)
        uv, front = _project(K, corners)
        col = _colour(group)
        for a, b in BOX_EDGES:
            if front[a] and front[b]:
                draw.line([tuple((uv[a] + 0.5) * scale), tuple((uv[b] + 0.5) * scale)], fill=col, width=2)
        if axis is not None:
            seg, ok = _project(K, np.stack([axis_from, axis_from + 0.3 * np.asarray(axis)]))
            if ok.all():
                draw.line([tuple((seg[0] + 0.5) * scale), tuple((seg[1] + 0.5) * scale)], fill=col, width=4)


def draw_prediction(frame, records: list[dict], out: Path, scale: int = 2) -> Path:
    from PIL import Image

    H, W = frame.depth.shape
    base = Image.fromarray(frame.rgb).resize((W * scale, H * scale), Image.NEAREST)
    pred, gt = base.copy(), base.copy()
    _draw(pred, frame.K, [(r["box"]["center"], r["box"]["rotation"], r["box"]["size"], r["instance"],
                           np.asarray(r["joint"]["origin"]), None if r["joint"]["type"] == "fixed" else r["joint"]["axis"])
                          for r in records], scale)
    ignored = {i.id for i in frame.instances if i.ignored}
    _draw(gt, frame.K, [(p.box.center, p.box.rotation, p.box.size, p.instance, p.joint.origin,
                         None if p.joint.type == "fixed" else p.joint.axis) for p in frame.parts
                        if p.instance not in ignored], scale)
    sheet = Image.new("RGB", (2 * W * scale, H * scale))
    sheet.paste(pred, (0, 0))
    sheet.paste(gt, (W * scale, 0))
    path = out / "prediction.png"
    sheet.save(path)
    _glb(records, out)
    return path


def _glb(records, out: Path) -> None:
    import trimesh

    scene = trimesh.Scene()
    for k, r in enumerate(records):
        if not r.get("mesh"):
            continue
        m = trimesh.load(out / r["mesh"], process=False, force="mesh")
        T = np.eye(4)
        T[:3, :3] = np.asarray(r["box"]["rotation"]) @ np.diag(r["box"]["size"])
        T[:3, 3] = r["box"]["center"]
        m.apply_transform(T)
        m.visual.face_colors = np.append(_colour(r["instance"]), 255)
        scene.add_geometry(m, node_name=f"part{k:02d}_instance{r['instance']}")
    if scene.geometry:
        scene.export(out / "prediction.glb")
