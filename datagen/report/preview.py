"""``datagen assets preview``: a contact sheet of every category, closed and opened.

Each model of the configured source (by default one per category from the procedural
library) is rendered alone in a plain room, once with every part closed and once with
every part at 70% of its ``d_max``, through the same render stage as the dataset.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _spec(model, states_frac: float, size: int, samples: int, cache: Path):
    from ..articulation.instance import make_instance
    from ..geometry import intrinsics, look_at
    from ..assets.textures import MaterialSpec
    from ..config import RenderConfig
    from ..scene.spec import CameraSpec, LightingSpec, RoomSpec, SceneSpec
    from ..visibility.raycast import Visibility
    from ..assets.lighting import hdr_pool

    probe = make_instance(model, False, np.ones(3))
    states = {p.index: states_frac * p.state_max for p in probe.parts}
    inst = make_instance(model, False, np.ones(3), states=states)
    inst.id = 1
    pts = np.concatenate([p.points(None, 3000) for p in inst.parts])
    lo, hi = pts.min(0), pts.max(0)
    center = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    eye = center + radius * np.array([0.9, 0.8, 2.0]) / np.linalg.norm([0.9, 0.8, 2.0]) * 2.6
    K = intrinsics(size, size, 40.0)
    cam = CameraSpec("00", look_at(eye, center).tolist(), K.tolist(), size, size, seed=1,
                     visibility={1: Visibility(1.0, 0.0)})
    room = RoomSpec([-20.0, 20.0], [-20.0, 20.0], 0.01, MaterialSpec(family="paint", color=[0.85] * 3, roughness=0.9),
                    MaterialSpec(family="paint", color=[0.85] * 3))
    hdr = hdr_pool("test", None, 2, cache, (64, 128))[1]
    return SceneSpec("test", 0, 0, 0, room, [inst], [cam], lighting=LightingSpec(hdr, 0.5, 1.2),
                     render=RenderConfig(samples=samples, denoise=True, adaptive_threshold=0.02, max_bounces=4))


def _front_arrow(draw, spec, model, x0: int, y0: int) -> None:
    """An arrow from the model's centre along its +z (the front it was aligned to)."""
    from ..geometry import project

    b = model.bounds()
    c = b.mean(0)
    tip = c + np.array([0.0, 0.0, 0.75 * (b[1][2] - b[0][2]) + 0.1])
    cam = spec.cameras[0]
    T = np.linalg.inv(np.asarray(cam.world_from_camera))
    uv, front = project(np.asarray(cam.K), np.stack([c, tip]) @ T[:3, :3].T + T[:3, 3])
    if front.all():
        (ax, ay), (bx, by) = uv + 0.5 + [x0, y0]
        draw.line([(ax, ay), (bx, by)], fill=(230, 30, 30), width=3)
        d = np.array([bx - ax, by - ay]) / max(np.hypot(bx - ax, by - ay), 1e-9)
        n = np.array([-d[1], d[0]])
        draw.polygon([(bx, by), tuple(np.array([bx, by]) - 10 * d + 5 * n), tuple(np.array([bx, by]) - 10 * d - 5 * n)],
                     fill=(230, 30, 30))
        draw.text((bx + 3, by - 10), "front", fill=(230, 30, 30))


def contact_sheet(cfg, out: str | Path, size: int = 256, samples: int = 16, per_category: int | None = 1) -> Path:
    """Every category's first ``per_category`` models (None: all), closed and at 70% open, with
    an arrow on their front (+z) and their alignment yaw, for reviewing a manifest."""
    from PIL import Image, ImageDraw

    from ..assets.library import load_entry, resolve_manifest
    from ..export.images import linear_to_srgb8
    from ..render.blender import BlenderSession

    man = resolve_manifest(cfg, progress=False)
    rows = []
    for cat in cfg.assets.categories:
        entries = [m for m in man.models if m.category == cat][:per_category]
        rows += [(cat, e.id) for e in entries]
    session = BlenderSession(cfg.render.device, cfg.render.threads)
    sheet = Image.new("RGB", (2 * size, len(rows) * (size + 18)), "white")
    draw = ImageDraw.Draw(sheet)
    try:
        for r, (cat, mid) in enumerate(rows):
            model = load_entry(man, mid, cfg)
            for c, frac in enumerate((0.0, 0.7)):
                spec = _spec(model, frac, size, samples, cfg.resolved_cache_dir())
                session.build(spec)
                fr = session.render(spec.cameras[0])
                sheet.paste(Image.fromarray(linear_to_srgb8(fr.rgb)), (c * size, r * (size + 18) + 18))
                _front_arrow(draw, spec, model, c * size, r * (size + 18) + 18)
            e = man.get(mid)
            status = e.front.get("status", "-") if e.front else "-"
            draw.text((4, r * (size + 18) + 3), f"{cat}  {mid}  ({len(model.articulated)} parts, yaw {e.yaw_deg:+.0f}, "
                                                f"front {status})  closed | opened 70%", fill="black")
    finally:
        session.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    return out
