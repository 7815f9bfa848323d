"""``python scripts/sensor_figures.py DATASET [--images DIR] [--pictures N]``: the sensor depth
(config ``sensor``) measured against the exact depth, as docs/SENSOR.md reports it.

Prints markdown tables: the valid share and error by distance band (median and RMS of the
relative error, beside the datasheet's 2% at 2 m grown linearly with distance, as a disparity
error grows), and the share of pixels the sensor leaves without depth near occlusion edges, on
dark surfaces and by part material family. With ``--images``, writes a picture of exact depth,
sensor depth and their difference for the first N frames (sensor-<frame>.png).
"""
from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

BANDS = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, np.inf)
EDGE_JUMP, EDGE_RADIUS = 0.05, 2  # a depth jump of 5% of the depth, and the pixels within 2 of it
DARK = 0.1  # sRGB luminance (0..1) below which a pixel counts as dark


def frame_classes(frame, spec) -> dict[str, np.ndarray]:
    """Pixel masks of a frame: occlusion edges, dark surfaces, and each part material family."""
    from scipy.ndimage import binary_dilation

    z = frame.depth
    jump = np.zeros_like(z, bool)
    for axis in (0, 1):
        a, b = np.take(z, range(z.shape[axis] - 1), axis), np.take(z, range(1, z.shape[axis]), axis)
        j = np.abs(a - b) > EDGE_JUMP * np.maximum(a, b)
        pad = [(0, 1) if k == axis else (0, 0) for k in (0, 1)]
        jump |= np.pad(j, pad)
    edges = binary_dilation(jump, iterations=EDGE_RADIUS)
    lum = (frame.rgb.astype(np.float64) / 255.0) @ np.array([0.2126, 0.7152, 0.0722])
    band = left_band(frame, spec.sensor.rig())
    out = {"left band (no match within the disparity range)": band, "occlusion edges": edges & ~band,
           "neither": ~edges & ~band, "dark (luminance < 0.1)": lum < DARK, "room (floor, walls)": frame.part == 0}
    ids = spec.part_ids()
    fam = defaultdict(lambda: np.zeros_like(z, bool))
    for (inst, part), pid in ids.items():
        choice = spec.part_materials.get(f"{inst}/{part}")
        fam[f"parts: {choice.surface.family}" if choice else "parts: original textures (test)"] |= frame.part == pid
    out.update(dict(fam))
    return out


def left_band(frame, rig) -> np.ndarray:
    """Colour pixels whose point the left imager sees in its first ``max_disparity`` columns,
    where the right image holds no match within the matcher's range (RealSense's invalid band)."""
    from datagen.geometry import backproject

    p = backproject(frame.depth, frame.K) - rig.imager_offset("left")
    with np.errstate(divide="ignore", invalid="ignore"):
        u = rig.fx * p[..., 0] / p[..., 2] + rig.K[0, 2]
    return (frame.depth > 0) & (u < rig.max_disparity())


def measure(root: Path):
    from datagen.io import Dataset
    from datagen.layout import SCENE_FILE
    from datagen.roots import Roots
    from datagen.scene.spec import SceneSpec

    ds = Dataset(root)
    band = defaultdict(lambda: {"n": 0, "valid": 0, "rel": []})
    cls = defaultdict(lambda: [0, 0])
    frames, specs = [], {}
    for ref in ds.frames():
        frame = ds.load(ref)
        if ref.path.parent not in specs:  # one scene.json read a scene, not a frame
            specs[ref.path.parent] = SceneSpec.read(ref.path.parent / SCENE_FILE, Roots.from_env(root), strict=False)
        spec = specs[ref.path.parent]
        s, z = frame.sensor_depth(), frame.depth
        seen = z > 0
        for lo, hi in zip(BANDS[:-1], BANDS[1:]):
            m = seen & (z >= lo) & (z < hi)
            ok = m & (s > 0)
            b = band[(lo, hi)]
            b["n"] += int(m.sum())
            b["valid"] += int(ok.sum())
            b["rel"].append((s[ok] - z[ok]) / z[ok])
        for name, m in frame_classes(frame, spec).items():
            m = m & seen
            cls[name][0] += int(m.sum())
            cls[name][1] += int((m & (s <= 0)).sum())
        frames.append((ref, z, s))
    return band, cls, frames


def tables(band, cls) -> str:
    total = sum(b["n"] for b in band.values())
    valid = sum(b["valid"] for b in band.values())
    lines = [f"Valid: {100 * valid / max(total, 1):.1f}% of the pixels with exact depth.", "",
             "| distance (m) | pixels | valid | median rel. error | RMS rel. error | datasheet at this distance |",
             "|---|---|---|---|---|---|"]
    for (lo, hi), b in band.items():
        if not b["n"]:
            continue
        rel = np.concatenate(b["rel"]) if b["rel"] else np.zeros(0)
        mid = (lo + min(hi, 8.0)) / 2
        med = f"{100 * np.median(np.abs(rel)):.2f}%" if rel.size else "–"
        rms = f"{100 * np.sqrt(np.mean(rel ** 2)):.2f}%" if rel.size else "–"
        hi_s = f"{hi:.0f}" if np.isfinite(hi) else "+"
        lines.append(f"| {lo:.0f}–{hi_s} | {100 * b['n'] / max(total, 1):.1f}% | {100 * b['valid'] / b['n']:.1f}% | "
                     f"{med} | {rms} | {2.0 * mid / 2.0:.1f}% |")
    lines += ["", "| pixels | share of pixels with exact depth | sensor gives no depth |", "|---|---|---|"]
    for name, (n, bad) in cls.items():
        if n:
            lines.append(f"| {name} | {100 * n / max(total, 1):.1f}% | {100 * bad / n:.1f}% |")
    return "\n".join(lines)


def pictures(frames, out: Path, count: int) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    for ref, z, s in frames[:count]:
        fig, ax = plt.subplots(1, 3, figsize=(13, 2.8))
        top = float(np.percentile(z[z > 0], 99)) if (z > 0).any() else 1.0
        depth_map, diff_map = plt.get_cmap("viridis").with_extremes(bad="black"), \
            plt.get_cmap("RdBu_r").with_extremes(bad="black")
        for a, img, title in ((ax[0], z, "exact depth"), (ax[1], s, "sensor depth (black: none)")):
            a.imshow(np.ma.masked_where(img <= 0, img), vmin=0, vmax=top, cmap=depth_map)
            a.set_title(title)
        both = (z > 0) & (s > 0)
        im = ax[2].imshow(np.ma.masked_where(~both, (s - z) * 100), cmap=diff_map, vmin=-10, vmax=10)
        ax[2].set_title("sensor - exact, cm")
        fig.colorbar(im, ax=ax[2], fraction=0.03)
        for a in ax:
            a.axis("off")
        fig.suptitle(f"{ref.split}/{ref.scene}/{ref.frame}")
        path = out / f"sensor-{ref.split}-{ref.scene}-{ref.frame}.jpg"
        fig.savefig(path, dpi=80, bbox_inches="tight", pil_kwargs={"quality": 85})
        plt.close(fig)
        written.append(path)
    return written


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", type=Path)
    p.add_argument("--images", type=Path, help="where the pictures go (none: no pictures)")
    p.add_argument("--pictures", type=int, default=3, help="frames pictured")
    a = p.parse_args(argv)
    from datagen.io import FrameError

    try:
        band, cls, frames = measure(a.dataset)
    except FrameError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not frames:
        print(f"error: {a.dataset}: no frames", file=sys.stderr)
        return 2
    print(tables(band, cls))
    if a.images:
        for path in pictures(frames, a.images, a.pictures):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
