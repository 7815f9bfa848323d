"""``datagen debug-scene``: a scene's labels drawn on its frames, and a GLB of the scene.

Per frame one PNG with four panels: the RGB with every part's projected box (current:
solid, closed: dashed), joint axes as arrows from their origins (revolute origins marked),
a label per part (category, joint type, state in degrees or centimetres) and ignored
instances crossed out; part mask and instance mask in distinct colours; depth colour map.
The GLB holds the posed part meshes, their boxes, joint axes and camera frusta, in the
world frame (glTF is y-up, like ours).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fileio import private_tmp
from ..geometry import project
from ..io import BOX_EDGES, box_corners
from ..io import Frame, load_frame
from ..roots import Roots



def palette(n: int) -> np.ndarray:
    """n distinct, saturated colours (RGB in [0, 1]); index 0 is reserved for background."""
    import colorsys

    out = [(0.0, 0.0, 0.0)]
    for k in range(1, n + 1):
        h = (k * 0.61803398875) % 1.0
        out.append(colorsys.hsv_to_rgb(h, 0.85, 0.95 if k % 2 else 0.75))
    return np.asarray(out)


def box_segments(K: np.ndarray, box) -> list[np.ndarray]:
    corners = box_corners(box.center, box.rotation, box.size)
    uv, front = project(K, corners)
    return [uv[[a, b]] for a, b in BOX_EDGES if front[a] and front[b]]


def part_label(frame: Frame, part) -> str:
    inst = next(i for i in frame.instances if i.id == part.instance)
    j = part.joint
    if j.type == "revolute":
        state = f"{np.degrees(j.state):.0f}/{np.degrees(j.state_max):.0f}°"
    elif j.type == "prismatic":
        state = f"{j.state * 100:.1f}/{j.state_max * 100:.1f} cm"
    else:
        state = "base"
    return f"{inst.category}:{part.name} {j.type} {state}"


def overlay(frame: Frame, scale: int = 2, labels: bool = True) -> tuple[np.ndarray, dict[int, tuple]]:
    """The RGB (upscaled by ``scale``) with boxes, axes and labels drawn in each part's colour.

    Lines are drawn without anti-aliasing in exact palette colours, so a program can find
    them again (the tests do). Returns the image and part id -> RGB colour.
    """
    from PIL import Image, ImageDraw, ImageFont

    H, W = frame.depth.shape
    colours = (palette(max([p.id for p in frame.parts], default=0) + 1) * 255).astype(int)
    img = Image.fromarray(frame.rgb).resize((W * scale, H * scale), Image.NEAREST)
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=max(8, 6 * scale))
    col = {p.id: tuple(int(c) for c in colours[p.id]) for p in frame.parts}

    def canvas(uv):  # OpenCV pixel coordinates -> the upscaled image, whose pixel (0, 0) spans [0, scale)
        return (np.asarray(uv) + 0.5) * scale

    def line(seg, c, width, dashed=False):
        a, b = canvas(seg)
        if not dashed:
            draw.line([tuple(a), tuple(b)], fill=c, width=width)
            return
        n = max(2, int(np.linalg.norm(b - a) / 6))
        for k in range(0, n, 2):
            p0, p1 = a + (b - a) * k / n, a + (b - a) * min(k + 1, n) / n
            draw.line([tuple(p0), tuple(p1)], fill=c, width=width)

    for p in frame.parts:
        for seg in box_segments(frame.K, p.box_closed):
            line(seg, col[p.id], 1, dashed=True)
        for seg in box_segments(frame.K, p.box):
            line(seg, col[p.id], 2)
        if p.joint.type != "fixed":
            start = p.joint.origin if p.joint.type == "revolute" else p.box.center
            length = 0.5 * float(np.max(p.box.size))
            uv, front = project(frame.K, np.stack([start, start + length * p.joint.axis]))
            if front.all():
                a, b = canvas(uv)
                draw.line([tuple(a), tuple(b)], fill=col[p.id], width=3)
                d = (b - a) / max(np.linalg.norm(b - a), 1e-9)
                nrm = np.array([-d[1], d[0]])
                head = [tuple(b), tuple(b - 8 * d + 4 * nrm), tuple(b - 8 * d - 4 * nrm)]
                draw.polygon(head, fill=col[p.id])
                if p.joint.type == "revolute":
                    draw.ellipse([a[0] - 4, a[1] - 4, a[0] + 4, a[1] + 4], outline=(0, 0, 0), fill=col[p.id])
    for p in frame.parts if labels else []:
        uv, front = project(frame.K, p.box.center[None])
        if front[0] and -0.5 <= uv[0, 0] < W - 0.5 and -0.5 <= uv[0, 1] < H - 0.5:
            x, y = canvas(uv[0])
            text = part_label(frame, p)
            box = draw.textbbox((x, y), text, font=font)
            draw.rectangle(box, fill=(0, 0, 0))
            draw.text((x, y), text, fill=(255, 255, 255), font=font)
    for inst in frame.instances if labels else []:
        m = frame.instance == inst.id
        if inst.ignored and m.any():
            vs, us = np.nonzero(m)
            x0, x1, y0, y1 = us.min() * scale, (us.max() + 1) * scale, vs.min() * scale, (vs.max() + 1) * scale
            draw.line([(x0, y0), (x1, y1)], fill=(255, 0, 0), width=3)
            draw.line([(x0, y1), (x1, y0)], fill=(255, 0, 0), width=3)
            draw.text((x0 + 2, y0 + 2), f"IGNORED {inst.category}", fill=(255, 0, 0), font=font)
    return np.asarray(img), col


PANEL_HEADER = 6  # plus 8 * scale pixels of title above each panel


def draw_frame(frame: Frame, path: Path, scale: int = 2) -> Path:
    """Four panels (scale x image size each): overlay, part mask, instance mask, depth."""
    import matplotlib
    from PIL import Image, ImageDraw

    H, W = frame.depth.shape
    over, _ = overlay(frame, scale)
    pcol = (palette(max([p.id for p in frame.parts], default=0) + 1) * 255).astype(np.uint8)
    icol = (palette(12)[::-1] * 255).astype(np.uint8)
    icol[0] = 0
    d = frame.depth
    valid = d > 0
    dn = np.zeros_like(d)
    if valid.any():
        lo, hi = np.percentile(d[valid], [1, 99])
        dn = np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1)
    depth_rgb = (matplotlib.colormaps["turbo"](dn)[..., :3] * 255).astype(np.uint8)
    depth_rgb[~valid] = 0
    up = lambda a: np.asarray(Image.fromarray(a).resize((W * scale, H * scale), Image.NEAREST))  # noqa: E731
    panels = [over, up(pcol[frame.part]), up(icol[np.clip(frame.instance, 0, len(icol) - 1)]), up(depth_rgb)]
    titles = ["RGB: boxes (solid current, dashed closed), joint axes, labels", "part mask", "instance mask",
              f"depth {d[valid].min():.2f}-{d[valid].max():.2f} m (turbo, 1-99 percentile)" if valid.any() else "depth"]
    from PIL import ImageFont

    head = 8 * scale + PANEL_HEADER
    font = ImageFont.load_default(size=8 * scale)
    sheet = Image.new("RGB", (2 * W * scale, 2 * (H * scale + head)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, (im, t) in enumerate(zip(panels, titles)):
        x, y = (k % 2) * W * scale, (k // 2) * (H * scale + head)
        draw.text((x + 4, y + 2), t if k else f"{frame.ref.split}/{frame.ref.scene}/{frame.ref.frame}  {t}",
                  fill=(0, 0, 0), font=font)
        sheet.paste(Image.fromarray(im), (x, y + head))
    sheet.save(path)
    return path


def part_geometry(inst, part, dataset: Path):
    """The posed part meshes, or where they are not at hand (a dataset copied without its
    caches), the dataset's own watertight part mesh placed by the part's box."""
    import trimesh

    from ..assets.model import AssetError
    from ..geometry import rigid
    from ..scene.posed import part_mesh_world, part_motion_world

    try:
        return part_mesh_world(inst, part)
    except AssetError:
        f = dataset / "assets" / inst.asset / "parts" / str(part.index) / "watertight.ply"
        if not f.exists():
            raise AssetError(f"{inst.asset} part {part.index}: neither its meshes nor {f} are at hand") from None
        m = trimesh.load(f, process=False)
        return m.apply_transform(part_motion_world(inst, part) @ rigid(np.diag(part.box_size), part.box_center))


def scene_glb(scene_dir: Path, path: Path, roots: Roots | None = None) -> Path:
    import trimesh

    from ..scene.posed import part_box_world
    from ..scene.spec import SceneSpec

    dataset = scene_dir.parent.parent
    spec = SceneSpec.read(scene_dir / "scene.json", (roots or Roots.from_env()).with_dataset(dataset), strict=False)
    ids = spec.part_ids()
    colours = (palette(max(ids.values(), default=0) + 1) * 255).astype(np.uint8)
    scene = trimesh.Scene()
    for inst in spec.instances:
        for p in inst.parts:
            pid = ids[(inst.id, p.index)]
            m = part_geometry(inst, p, dataset)
            m.visual.face_colors = np.append(colours[pid], 255)
            scene.add_geometry(m, node_name=f"instance{inst.id}_part{pid}_{p.name}")
            c, R, s = part_box_world(inst, p)
            corners = box_corners(c, R, s)
            scene.add_geometry(trimesh.load_path(corners[np.array(BOX_EDGES)]), node_name=f"box{pid}")
            if p.joint_type != "fixed":
                W = inst.world_from_object() @ p.motion()
                start = W[:3, :3] @ np.asarray(p.origin if p.joint_type == "revolute" else p.box_center) + W[:3, 3]
                axis = W[:3, :3] @ np.asarray(p.axis)
                shaft = trimesh.creation.cylinder(radius=0.006, segment=[start, start + 0.4 * axis])
                shaft.visual.face_colors = np.append(colours[pid], 255)
                scene.add_geometry(shaft, node_name=f"axis{pid}")
    for cam in spec.cameras:
        T = np.asarray(cam.world_from_camera)
        K = np.asarray(cam.K)
        d = 0.3
        pts = np.array([[0, 0, 0]] + [[(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d]
                                      for u, v in ((-0.5, -0.5), (cam.width - 0.5, -0.5), (cam.width - 0.5, cam.height - 0.5),
                                                   (-0.5, cam.height - 0.5))])
        w = pts @ T[:3, :3].T + T[:3, 3]
        segs = [w[[0, k]] for k in range(1, 5)] + [w[[k, k % 4 + 1]] for k in range(1, 5)]
        scene.add_geometry(trimesh.load_path(np.stack(segs)), node_name=f"camera{cam.id}")
    path.parent.mkdir(parents=True, exist_ok=True)
    scene.export(path)
    return path


def debug_existing(scene_dir: Path, out: Path, roots: Roots | None = None) -> list[Path]:
    """Draw every frame of a scene folder and write its GLB; needs nothing but the dataset."""
    if not (scene_dir / "scene.json").is_file():
        raise FileNotFoundError(f"{scene_dir}: not a scene folder (no scene.json); expected DATA_DIR/<split>/<scene_id>")
    out.mkdir(parents=True, exist_ok=True)
    split, scene = scene_dir.parent.name, scene_dir.name
    paths = []
    for fr in sorted((f for f in scene_dir.iterdir() if f.is_dir()), key=lambda p: int(p.name)):
        paths.append(draw_frame(load_frame(fr), out / f"{split}-{scene}-{fr.name}.png"))
    paths.append(scene_glb(scene_dir, out / f"{split}-{scene}.glb", roots))
    return paths


def debug_fresh(cfg, split: str, index: int, out: Path) -> list[Path]:
    """Sample and render one scene of the config on the spot, then draw it."""
    from ..assets.library import asset_roots
    from ..pipeline import generate_scene

    with private_tmp("debug") as tmp:
        return debug_existing(generate_scene(cfg, split, index, tmp), out, asset_roots(cfg))
