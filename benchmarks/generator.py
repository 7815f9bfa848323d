"""``make bench``: speed and memory figures, printed (never asserted in tests).

    python -m benchmarks                  # all sections at their default sizes
    python -m benchmarks scene render     # some sections
    python -m benchmarks memory --frames 400
    python -m benchmarks shapes --all-methods --markdown docs/SHAPES.md

scene:  placement + cameras + visibility of 4-instance scenes, pinned to one core, and the
        share of sampled cameras rejected (and why).
render: the default config with warm caches: seconds per frame by stage (scene sampling,
        visibility, Blender scene build, Cycles render, export), and the overhead ratio
        (end-to-end wall time / Cycles render time).
memory: one worker rendering many frames (tiny images, so it is quick; --full for the default
        config's size): resident memory every 50 frames and the peak.
shapes: seconds per part for the configured watertight method on every part, and for the
        alternatives on a few parts (--all-methods: on all, about 40 minutes).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
REPO_CONFIG = REPO / "configs" / "default.yaml"


def _cfg(overrides=(), cache=None):
    from datagen.config import load_config

    over = list(overrides)
    if cache:
        over.append(f"cache_dir={cache}")
    return load_config(REPO_CONFIG, over)


def _rss_mb() -> tuple[float, float]:
    cur = peak = 0.0
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                cur = int(line.split()[1]) / 1024
            elif line.startswith("VmHWM:"):
                peak = int(line.split()[1]) / 1024
    return cur, peak


class one_core:
    """Pin this process to one CPU for a measurement (a no-op where affinity is unsupported).

    Linux affinity is per thread, and numpy's BLAS and embree start their worker threads
    early, so every thread of the process is pinned, not only the calling one."""

    @staticmethod
    def _threads() -> list[int]:
        try:
            return [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            return [0]

    def _set(self, cpus) -> None:
        for tid in self._threads():
            try:
                os.sched_setaffinity(tid, cpus)
            except ProcessLookupError:  # the thread ended meanwhile
                pass

    def __enter__(self):
        try:
            self.before = os.sched_getaffinity(0)
            self._set({min(self.before)})
            self.pinned = True
        except (AttributeError, OSError):
            self.pinned = False
        return self

    def __exit__(self, *exc):
        if self.pinned:
            self._set(self.before)


def bench_scene(n: int, cache) -> dict:
    from datagen.assets.library import resolve_manifest
    from datagen.assets.lighting import hdr_pool
    from datagen.scene.sample import sample_scene

    cfg = _cfg(["scene.instances=[4,4]"], cache)
    man = resolve_manifest(cfg, progress=False)
    pool = hdr_pool("trainval", None, cfg.lighting.pool["trainval"], cfg.resolved_cache_dir(), cfg.lighting.resolution)
    sample_scene(cfg, man, "trainval", 10_000, pool)  # load models once
    tot = {"placement": 0.0, "cameras": 0.0}
    sampled = accepted = 0
    reasons: dict = {}
    with one_core() as pin:
        t = time.perf_counter()
        for i in range(n):
            tm: dict = {}
            s = sample_scene(cfg, man, "trainval", i, pool, tm)
            for k in tot:
                tot[k] += tm[k]
            sampled += s.log["cameras_sampled"]
            accepted += len(s.cameras)
            for k, v in s.log["camera_rejections"].items():
                reasons[k] = reasons.get(k, 0) + v
        wall = time.perf_counter() - t
    pinned = pin.pinned
    out = {"scenes": n, "one_core": pinned, "seconds_per_scene": wall / n,
           "placement_seconds_per_scene": tot["placement"] / n, "cameras_visibility_seconds_per_scene": tot["cameras"] / n,
           "cameras_sampled": sampled, "cameras_rejected_share": 1 - accepted / max(sampled, 1), "rejections": reasons}
    print(f"[scene] 4-instance scenes, {'one core' if pinned else 'all cores'}: {out['seconds_per_scene']:.3f} s/scene "
          f"(instances + placement {out['placement_seconds_per_scene']:.3f} s, cameras + visibility "
          f"{out['cameras_visibility_seconds_per_scene']:.3f} s; target < 1 s)")
    print(f"[scene] cameras sampled {sampled}, rejected {out['cameras_rejected_share'] * 100:.1f}% {reasons}")
    return out


def bench_render(scenes: int, cache) -> dict:
    from datagen.pipeline import generate

    cfg = _cfg([], cache)
    cfg.splits = {"trainval": cfg.splits["trainval"].model_copy(update={"scenes": scenes})}
    with tempfile.TemporaryDirectory() as tmp:
        warm = cfg.model_copy(deep=True)
        warm.splits = {"trainval": warm.splits["trainval"].model_copy(update={"scenes": 1})}
        generate(warm, Path(tmp) / "warm", progress=False)  # procedural library, HDR maps, shapes
        t = time.perf_counter()
        summary = generate(cfg, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - t
    tm = summary["timings"]
    frames = max(tm["frames"], 1)
    scene_only = tm["scene_seconds"]
    out = {"frames": tm["frames"], "wall_seconds": wall, "device": "see scene.json log",
           "per_frame": {"scene_sampling": (scene_only - tm.get("cameras_seconds", 0)) / frames,
                         "visibility": tm.get("cameras_seconds", 0) / frames,
                         "blender_build": tm["build_seconds"] / frames, "cycles_render": tm["render_seconds"] / frames,
                         "export": tm["export_seconds"] / frames, "end_to_end": wall / frames},
           "overhead_ratio": wall / max(tm["render_seconds"], 1e-9)}
    pf = out["per_frame"]
    print(f"[render] default config, warm caches, {tm['frames']} frames at {cfg.camera.width}x{cfg.camera.height}, "
          f"{cfg.render.samples} samples: {pf['end_to_end']:.2f} s/frame end to end")
    print("[render] per frame: " + ", ".join(f"{k} {v:.3f} s" for k, v in pf.items() if k != "end_to_end"))
    print(f"[render] overhead ratio (wall / Cycles) {out['overhead_ratio']:.3f} (target <= 1.25)")
    return out


def bench_memory(frames: int, cache, full: bool = False) -> dict:
    from datagen.assets.library import resolve_manifest
    from datagen.assets.lighting import hdr_pool
    from datagen.export.writer import write_frame
    from datagen.render.blender import BlenderSession
    from datagen.scene.sample import sample_scene

    small = ["camera.width=160", "camera.height=90", "render.samples=1", "render.denoise=false"]
    cfg = _cfg(([] if full else small) + ["camera.per_scene=5"], cache)
    print(f"[memory] {'default config' if full else 'tiny images (160x90, 1 sample)'}, one worker")
    man = resolve_manifest(cfg, progress=False)
    pool = hdr_pool("trainval", None, cfg.lighting.pool["trainval"], cfg.resolved_cache_dir(), cfg.lighting.resolution)
    session = BlenderSession("cpu")
    done, marks, i = 0, [], 0
    start = _rss_mb()[0]
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        while done < frames:
            spec = sample_scene(cfg, man, "trainval", 20_000 + i, pool)
            i += 1
            session.build(spec)
            for cam in spec.cameras:
                fr = session.render(cam)
                write_frame(Path(tmp) / f"{i}" / cam.id, spec, cam, fr.rgb, fr.depth, fr.part)
                done += 1
                if done % 50 == 0:
                    cur, peak = _rss_mb()
                    marks.append({"frames": done, "rss_mb": cur, "peak_mb": peak})
                    print(f"[memory] {done:4d} frames ({i} scenes): resident {cur:7.1f} MB, peak {peak:7.1f} MB", flush=True)
    session.close()
    growth = marks[-1]["rss_mb"] - marks[0]["rss_mb"] if len(marks) > 1 else 0.0
    print(f"[memory] {done} frames in {time.perf_counter() - t:.0f} s; resident at start {start:.0f} MB, "
          f"growth from frame 50 to {done}: {growth:+.1f} MB")
    return {"frames": done, "scenes": i, "marks": marks, "growth_mb": growth}


def _shape_parts():
    from datagen.assets.loader import load_model
    from datagen.assets.procedural import build_model
    from datagen.categories import CATEGORIES
    from datagen.shape.cache import asset_parts, part_pieces, to_normalized

    shared = REPO.parent / "shared" / "fixtures" / "partnet_mobility"
    out = []
    tmp = Path(tempfile.mkdtemp(prefix="datagen-bench-"))
    for c in CATEGORIES:  # the base and the first articulated part of one model per category
        m = load_model(build_model(c, 0, tmp), source="procedural")
        out += [("procedural", f"{m.model_id}/{p.index}", [to_normalized(x, p.box_center, p.box_size) for x in part_pieces(p)])
                for p in asset_parts(m, False)[:2]]
    if shared.is_dir():
        fixture = []
        for d in sorted(shared.iterdir()):
            m = load_model(d)
            fixture += [("partnet", f"{m.model_id}/{p.index}", [to_normalized(x, p.box_center, p.box_size) for x in part_pieces(p)])
                        for p in asset_parts(m, False)]
        out += fixture
    else:
        print(f"[shapes] {shared} not found: PartNet-Mobility parts left out")
    return out


def _parse_methods(text: str) -> list[tuple[str, int, dict]]:
    """'tsdf@256:image=640,flood_fill@96,alpha_wrap:alpha=1:offset=0.2' -> the bench's
    (method, resolution, keyword arguments) rows."""
    out = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        head, *options = item.split(":")
        method, _, res = head.partition("@")
        if method not in ("flood_fill", "tsdf", "mesh2sdf", "alpha_wrap", "auto"):
            raise SystemExit(f"--methods: unknown method {method!r} in {item!r}")
        try:
            kw = {k: float(v) if "." in v else int(v) for k, _, v in (o.partition("=") for o in options)}
            out.append((method, int(res) if res else 0, kw))
        except ValueError:
            raise SystemExit(f"--methods: {item!r}: expected method@resolution:key=number") from None
    return out


def bench_shapes(all_methods: bool, markdown: str | None, cache, alt_parts: int = 4, methods: str | None = None) -> dict:
    import numpy as np

    from datagen.shape.compare import markdown_table, measure, summarize

    cfg = _cfg([], cache)
    parts = _shape_parts()
    chosen = [(cfg.shape.method, cfg.shape.resolution, {})]
    alternatives = [("flood_fill", 96, {}), ("flood_fill", 128, {}), ("tsdf", 128, {}), ("mesh2sdf", 128, {}),
                    ("alpha_wrap", 0, {"alpha": 1.0, "offset": 0.2}), ("alpha_wrap", 0, {"alpha": 2.0, "offset": 0.1})]
    if methods:
        alternatives = _parse_methods(methods)
    # the alternatives are slow (TSDF and mesh2sdf take 15-20 s a part): by default they run on
    # a few parts of each source, with --all-methods on all of them
    by_source = {}
    for k, (source, _, _) in enumerate(parts):
        by_source.setdefault(source, []).append(k)
    sample = set() if not alt_parts else {k for ks in by_source.values() for k in ks[:: max(1, len(ks) // alt_parts)][:alt_parts]}
    from tqdm import tqdm

    from datagen.shape.occupancy import OccupancySampler
    from datagen.shape.watertight import make_watertight

    rows, occ_times = [], []
    with one_core() as pin:
        for k, (source, name, pieces) in enumerate(tqdm(parts, desc="[shapes] parts", unit="part", file=sys.stderr)):
            for method, res, kw in chosen + (alternatives if all_methods or k in sample else []):
                if method == "mesh2sdf" and importlib.util.find_spec("mesh2sdf") is None:
                    continue
                if method in ("auto", "alpha_wrap") and not kw:
                    kw = {"alpha": cfg.shape.alpha, "offset": cfg.shape.offset}
                r = measure(pieces, method, res or 128, 3000, name, **kw)
                label = f"{method}@{res}" if method in ("flood_fill", "tsdf", "mesh2sdf") else method
                if "alpha" in kw:
                    label += f"(alpha {kw['alpha']}%, offset {kw['offset']}%)"
                elif kw:
                    label += "(" + ", ".join(f"{k} {v}" for k, v in kw.items()) + ")"
                rows.append({**r, "method": label, "source": source, "part": name})
        for _, name, pieces in parts[:: max(1, len(parts) // 8)]:
            w = make_watertight(pieces, cfg.shape.method, cfg.shape.resolution, cfg.shape.padding,
                                alpha=cfg.shape.alpha, offset=cfg.shape.offset)
            t = time.perf_counter()
            OccupancySampler(w, cfg.shape.surface_sigmas).sample(cfg.shape.occupancy_points, np.random.default_rng(0))
            occ_times.append(time.perf_counter() - t)
    print(f"[shapes] occupancy samples ({cfg.shape.occupancy_points} points, 3-ray majority vote): "
          f"{np.mean(occ_times):.2f} s/part mean over {len(occ_times)} parts")
    result = {}
    for source in ("procedural", "partnet"):
        sub = [r for r in rows if r["source"] == source]
        if not sub:
            continue
        summ = summarize(sub)
        result[source] = summ
        print(f"[shapes] {source} parts ({len({r['part'] for r in sub})} parts; alternatives on "
              f"{'all' if all_methods else len({r['part'] for r in sub if not r['method'].startswith(cfg.shape.method)})}):")
        for s in summ:
            print(f"[shapes]   {s['method']:16s} {s['seconds_mean']:.2f} s/part mean, {s['seconds_max']:.2f} max; "
                  f"closed {s['closed_pct']:.0f}%; Chamfer {s['chamfer_pct_mean']:.3f}% of diag (max {s['chamfer_pct_max']:.3f}); "
                  f"min recall {s['recall_min']:.3f}")
    if markdown:
        text = "\n".join(f"### {src} parts\n\n" + markdown_table(s) for src, s in result.items())
        Path(markdown).write_text(text)
        print(f"[shapes] wrote {markdown}")
    per_part = [r["seconds_total"] for r in rows if r.get("method", "").startswith(cfg.shape.method) and "error" not in r]
    print(f"[shapes] chosen method '{cfg.shape.method}': {np.mean(per_part):.2f} s/part mean over {len(per_part)} parts, "
          f"{'one core' if pin.pinned else 'all cores'} (target <= 2 s on one core)")
    return result


SECTIONS = ("scene", "render", "memory", "shapes")


def main(argv=None) -> int:
    warnings.filterwarnings("ignore")
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n\n")[0])
    p.add_argument("sections", nargs="*", default=list(SECTIONS), metavar="section",
                   help=f"some of {', '.join(SECTIONS)} (default: all)")
    p.add_argument("--scenes", type=int, default=20, help="scene section: 4-instance scenes")
    p.add_argument("--render-scenes", type=int, default=4, help="render section: scenes of the default config")
    p.add_argument("--frames", type=int, default=200, help="memory section: frames in one worker")
    p.add_argument("--all-methods", action="store_true", help="shapes: measure the alternatives on every part")
    p.add_argument("--alt-parts", type=int, default=2, help="shapes: parts per source the alternatives run on")
    p.add_argument("--methods", help="shapes: alternatives to measure instead of the default set, e.g. tsdf@256,flood_fill@96")
    p.add_argument("--full", action="store_true", help="memory: at the default config's size instead of tiny images")
    p.add_argument("--markdown", help="shapes: write the comparison table here")
    p.add_argument("--cache", help="cache folder (default: the config's)")
    p.add_argument("--json", help="write all figures to this file")
    args = p.parse_args(argv)
    bad = [s for s in args.sections if s not in SECTIONS]
    if bad:  # argparse checks a list default against choices, so the check is here
        p.error(f"unknown section {bad[0]!r}; choose from {', '.join(SECTIONS)}")
    out = {}
    for s in args.sections:
        if s == "scene":
            out[s] = bench_scene(args.scenes, args.cache)
        elif s == "render":
            out[s] = bench_render(args.render_scenes, args.cache)
        elif s == "memory":
            out[s] = bench_memory(args.frames, args.cache, args.full)
        elif s == "shapes":
            out[s] = bench_shapes(args.all_methods, args.markdown, args.cache, args.alt_parts, args.methods)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
