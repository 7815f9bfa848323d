"""``datagen debug-scene``: a scene's labels drawn on its frames, and a GLB of the scene.

Per frame one PNG with four panels: the RGB with every part's projected box (current:
solid, closed: dashed), joint axes as arrows from their origins (revolute origins marked),
a label per part (category, joint type, state in degrees or centimetres) and ignored
instances crossed out; part mask and instance mask in distinct colours; depth colour map.
The GLB holds the posed part meshes, their boxes, joint axes and camera frusta, in the
world frame (glTF is y-up, like ours).
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from ..geometry import box_corners
from ..io import Frame, load_frame

EDGES = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)]


def palette(n: int) -> np.ndarray:
    """n distinct, saturated colours (RGB in [0, 1]); index 0 is reserved for background."""
    import colorsys

    out = [(0.0, 0.0, 0.0)]
    for k in range(1, n + 1):
        h = (k * 0.61803398875) % 1.0
        out.append(colorsys.hsv_to_rgb(h, 0.85, 0.95 if k % 2 else 0.75))
    return np.asarray(out)


def project(K: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (continuous; pixel centres at +0.5) and a mask of points in front."""
    z = pts[:, 2]
    front = z > 1e-3
    uv = (pts @ K.T)[:, :2] / np.where(front, z, 1.0)[:, None]
    return uv, front


def box_segments(K: np.ndarray, box) -> list[np.ndarray]:
    corners = box_corners(box.center, box.rotation, box.size)
    uv, front = project(K, corners)
    return [uv[[a, b]] for a, b in EDGES if front[a] and front[b]]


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


def draw_frame(frame: Frame, path: Path, dpi: int = 100) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    H, W = frame.depth.shape
    colours = palette(max([p.id for p in frame.parts], default=0) + 1)
    fig, axes = plt.subplots(2, 2, figsize=(2 * W / dpi, 2 * H / dpi + 0.4), dpi=dpi)
    ax = axes[0, 0]
    ax.imshow(frame.rgb, extent=(0, W, H, 0))
    ignored = {i.id for i in frame.instances if i.ignored}
    for p in frame.parts:
        c = colours[p.id]
        for seg in box_segments(frame.K, p.box_closed):
            ax.plot(seg[:, 0], seg[:, 1], color=c, lw=0.8, ls=(0, (3, 3)), antialiased=False)
        for seg in box_segments(frame.K, p.box):
            ax.plot(seg[:, 0], seg[:, 1], color=c, lw=1.2, antialiased=False)
        if p.joint.type != "fixed":
            start = p.joint.origin if p.joint.type == "revolute" else p.box.center
            length = 0.5 * float(np.max(p.box.size))
            uv, front = project(frame.K, np.stack([start, start + length * p.joint.axis]))
            if front.all():
                ax.annotate("", xy=uv[1], xytext=uv[0], arrowprops=dict(arrowstyle="->", color=c, lw=1.5))
                if p.joint.type == "revolute":
                    ax.plot(*uv[0], marker="o", ms=4, color=c, mec="k", mew=0.5)
        uv, front = project(frame.K, p.box.center[None])
        if front[0] and 0 <= uv[0, 0] < W and 0 <= uv[0, 1] < H:
            ax.text(uv[0, 0], uv[0, 1], part_label(frame, p), fontsize=5, color="w",
                    bbox=dict(facecolor=c, alpha=0.7, lw=0, pad=1))
    for inst in frame.instances:
        m = frame.instance == inst.id
        if inst.id in ignored and m.any():
            vs, us = np.nonzero(m)
            ax.plot([us.min(), us.max()], [vs.min(), vs.max()], color="r", lw=2)
            ax.plot([us.min(), us.max()], [vs.max(), vs.min()], color="r", lw=2)
            ax.text(us.min(), vs.min(), f"ignored {inst.category}", color="r", fontsize=6)
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_title("RGB, boxes (solid: current, dashed: closed), joint axes", fontsize=7)
    axes[0, 1].imshow(colours[frame.part], extent=(0, W, H, 0), interpolation="nearest")
    axes[0, 1].set_title("part mask", fontsize=7)
    inst_col = palette(max([i.id for i in frame.instances], default=0) + 3)[::-1][: max(frame.instance.max() + 1, 1)]
    inst_col[0] = 0
    axes[1, 0].imshow(inst_col[frame.instance], extent=(0, W, H, 0), interpolation="nearest")
    axes[1, 0].set_title("instance mask", fontsize=7)
    d = np.where(frame.depth > 0, frame.depth, np.nan)
    im = axes[1, 1].imshow(d, cmap="turbo", extent=(0, W, H, 0), interpolation="nearest")
    fig.colorbar(im, ax=axes[1, 1], fraction=0.03, label="z-depth (m)")
    axes[1, 1].set_title("depth", fontsize=7)
    for a in axes.ravel():
        a.set_xticks([])
        a.set_yticks([])
    ref = frame.ref
    fig.suptitle(f"{ref.split}/{ref.scene}/{ref.frame}  {len(frame.instances)} instances, {len(frame.parts)} parts",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def scene_glb(scene_dir: Path, path: Path) -> Path:
    import trimesh

    from ..scene.sample import part_box_world, part_mesh_world
    from ..scene.spec import SceneSpec

    spec = SceneSpec.read(scene_dir / "scene.json")
    ids = spec.part_ids()
    colours = (palette(max(ids.values(), default=0) + 1) * 255).astype(np.uint8)
    scene = trimesh.Scene()
    for inst in spec.instances:
        for p in inst.parts:
            pid = ids[(inst.id, p.index)]
            m = part_mesh_world(inst, p)
            m.visual.face_colors = np.append(colours[pid], 255)
            scene.add_geometry(m, node_name=f"instance{inst.id}_part{pid}_{p.name}")
            c, R, s = part_box_world(inst, p)
            corners = box_corners(c, R, s)
            scene.add_geometry(trimesh.load_path(corners[np.array(EDGES)]), node_name=f"box{pid}")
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
                                      for u, v in ((0, 0), (cam.width, 0), (cam.width, cam.height), (0, cam.height))])
        w = pts @ T[:3, :3].T + T[:3, 3]
        segs = [w[[0, k]] for k in range(1, 5)] + [w[[k, k % 4 + 1]] for k in range(1, 5)]
        scene.add_geometry(trimesh.load_path(np.stack(segs)), node_name=f"camera{cam.id}")
    path.parent.mkdir(parents=True, exist_ok=True)
    scene.export(path)
    return path


def debug_existing(scene_dir: Path, out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    split, scene = scene_dir.parent.name, scene_dir.name
    paths = []
    for fr in sorted((f for f in scene_dir.iterdir() if f.is_dir()), key=lambda p: int(p.name)):
        paths.append(draw_frame(load_frame(fr), out / f"{split}-{scene}-{fr.name}.png"))
    paths.append(scene_glb(scene_dir, out / f"{split}-{scene}.glb"))
    return paths


def debug_fresh(cfg, split: str, index: int, out: Path) -> list[Path]:
    """Sample and render one scene of the config on the spot, then draw it."""
    from ..assets.library import resolve_manifest
    from ..assets.lighting import hdr_pool
    from ..pipeline import _Worker

    man = resolve_manifest(cfg, progress=False)
    pools = {split: hdr_pool(split, cfg.lighting.hdr_dir, cfg.lighting.pool[split], cfg.resolved_cache_dir(),
                             cfg.lighting.resolution, cfg.assets.test_fraction)}
    tmp = Path(tempfile.mkdtemp(prefix="datagen-debug-"))
    res = _Worker(cfg, man, pools, tmp).run(split, index)
    if res.error:
        raise RuntimeError(f"{split} scene {index}: {res.error}")
    return debug_existing(tmp / split / f"{index:06d}", out)
