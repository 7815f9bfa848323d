"""Render quality per second: Cycles settings against a converged reference of the same frames.

    python -m benchmarks quality                       # the grid on 3 frames at half size, 1,024-sample references
    python -m benchmarks quality --quality-scale 1     # at the config's size (4x the time)

For a fixed set of frames of the default config (procedural models of both splits, and
PartNet-Mobility fixture scenes of one-part and several-joint models where ``../shared`` is
there; frames in the order of ``picks`` below), a reference is rendered once with
``--reference-samples`` samples, no adaptive sampling and no denoiser, and cached under the
cache folder. Every setting of the grid then renders the same frames (same scene, same
camera, same seed) and is scored on the 8-bit sRGB image that ``rgb.png`` stores: PSNR and
SSIM against the reference, mean and worst frame, seconds per frame for Cycles alone and end
to end (scene build shared over the config's frames per scene, plus export; with
``--quality-cameras N`` the scene's first N cameras are rendered and the seconds are their mean,
so what later cameras reuse under persistent data counts as in a run). Printed as a
table with the Pareto front (no other setting is both faster and better on the worst frame),
and the pick: the fastest setting whose worst frame reaches ``--min-psnr`` dB.

A 1,024-sample reference is not noise-free, and its noise counts against every setting. With
``--reference-noise`` a second reference of each frame is rendered with another seed (cached
too): their difference measures that noise, printed as the reference's own PSNR against the
converged image, and each setting also gets its PSNR against the converged image estimated
(``converged_psnr``). The pick stays on the PSNR against the reference.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from datagen.export.images import linear_to_srgb8

REPO = Path(__file__).resolve().parents[1]
FIXTURES = {"partnet": REPO.parent / "shared" / "fixtures" / "partnet_mobility",  # one moving part each
            "partnet-more": REPO.parent / "shared" / "fixtures" / "partnet_mobility_more"}  # several joints

# (label, render overrides); the first group sweeps samples, the rest vary one thing at 4 or 8;
# "guides fast": the render stage denoises, with OpenImageDenoise's fast network on the guides
GRID = [
    ("1 spp", {"samples": 1}),
    ("2 spp", {"samples": 2}),
    ("4 spp", {"samples": 4}),
    ("8 spp", {"samples": 8}),
    ("16 spp", {"samples": 16}),
    ("32 spp", {"samples": 32}),
    ("64 spp", {"samples": 64}),
    ("8 spp, no denoiser", {"samples": 8, "denoise": False}),
    ("64 spp, no denoiser", {"samples": 64, "denoise": False}),
    ("4 spp, no guides", {"samples": 4, "denoise_guides": False}),
    ("8 spp, no guides", {"samples": 8, "denoise_guides": False}),
    ("4 spp, prefilter fast", {"samples": 4, "denoise_prefilter": "fast"}),
    ("4 spp, prefilter none", {"samples": 4, "denoise_prefilter": "none"}),
    ("4 spp, 2 bounces", {"samples": 4, "max_bounces": 2}),
    ("4 spp, 8 bounces", {"samples": 4, "max_bounces": 8}),
    ("8 spp, 2 bounces", {"samples": 8, "max_bounces": 2}),
    ("4 spp, light tree", {"samples": 4, "light_tree": True}),
    ("4 spp, no caustics", {"samples": 4, "caustics": False}),
    ("4 spp, clamp 3", {"samples": 4, "clamp_indirect": 3.0}),
    ("8 spp, adaptive 0.01", {"samples": 8, "adaptive_threshold": 0.01}),
    ("8 spp, adaptive 0.1", {"samples": 8, "adaptive_threshold": 0.1}),
    ("16 spp, adaptive 0.1", {"samples": 16, "adaptive_threshold": 0.1}),
    ("8 spp, denoiser balanced", {"samples": 8, "denoise_quality": "balanced"}),
    ("8 spp, denoiser fast", {"samples": 8, "denoise_quality": "fast"}),
    ("4 spp, denoiser balanced", {"samples": 4, "denoise_quality": "balanced"}),
    ("6 spp, denoiser balanced", {"samples": 6, "denoise_quality": "balanced"}),
    ("16 spp, denoiser balanced", {"samples": 16, "denoise_quality": "balanced"}),
    ("8 spp, denoiser balanced, prefilter fast", {"samples": 8, "denoise_quality": "balanced",
                                                  "denoise_prefilter": "fast"}),
    ("8 spp, prefilter fast", {"samples": 8, "denoise_prefilter": "fast"}),
    ("6 spp", {"samples": 6}),
    ("12 spp", {"samples": 12}),
    ("12 spp, prefilter fast", {"samples": 12, "denoise_prefilter": "fast"}),
    ("16 spp, prefilter fast", {"samples": 16, "denoise_prefilter": "fast"}),
    ("8 spp, path guiding", {"samples": 8, "path_guiding": True}),
    ("4 spp, path guiding", {"samples": 4, "path_guiding": True}),
    ("8 spp, glossy 2", {"samples": 8, "glossy_bounces": 2}),
    ("8 spp, transmission 4, transparent 4", {"samples": 8, "transmission_bounces": 4, "transparent_bounces": 4}),
    ("8 spp, tile 256", {"samples": 8, "tile_size": 256}),
    ("8 spp, BVH spatial splits", {"samples": 8, "bvh_spatial_splits": True}),
    ("8 spp, textures 512", {"samples": 8, "texture_limit": 512}),
    ("8 spp, textures 128", {"samples": 8, "texture_limit": 128}),
    ("8 spp, world map 256", {"samples": 8, "world_map_resolution": 256}),
    ("8 spp, world map automatic", {"samples": 8, "world_map_resolution": 0}),
    ("8 spp, no persistent data", {"samples": 8, "persistent_data": False}),
    ("5 spp", {"samples": 5}),
    ("48 spp", {"samples": 48}),
    ("6 spp, tabulated Sobol", {"samples": 6, "sampling_pattern": "tabulated_sobol"}),
    ("8 spp, tabulated Sobol", {"samples": 8, "sampling_pattern": "tabulated_sobol"}),
    ("32 spp, tabulated Sobol", {"samples": 32, "sampling_pattern": "tabulated_sobol"}),
    ("6 spp, automatic pattern", {"samples": 6, "sampling_pattern": "automatic"}),
    ("9 spp, denoiser balanced", {"samples": 9, "denoise_quality": "balanced"}),
    ("6 spp, own denoiser, guides high", {"samples": 6, "denoise_prefilter_quality": "high"}),
    ("5 spp, guides fast", {"samples": 5, "denoise_prefilter_quality": "fast"}),
    ("6 spp, guides fast", {"samples": 6, "denoise_prefilter_quality": "fast"}),
    ("7 spp, guides fast", {"samples": 7, "denoise_prefilter_quality": "fast"}),
    ("8 spp, guides fast", {"samples": 8, "denoise_prefilter_quality": "fast"}),
    ("28 spp, guides fast", {"samples": 28, "denoise_prefilter_quality": "fast"}),
    ("32 spp, guides fast", {"samples": 32, "denoise_prefilter_quality": "fast"}),
    ("7 spp, guides fast, diffuse 3", {"samples": 7, "denoise_prefilter_quality": "fast", "diffuse_bounces": 3}),
    ("7 spp, guides fast, camera detail", {"samples": 7, "denoise_prefilter_quality": "fast",
                                              "indirect_detail": False}),
    ("6 spp, guides fast, camera detail", {"samples": 6, "denoise_prefilter_quality": "fast",
                                              "indirect_detail": False}),
    ("5 spp, guides fast, camera detail", {"samples": 5, "denoise_prefilter_quality": "fast",
                                              "indirect_detail": False}),
    ("32 spp, camera detail", {"samples": 32, "indirect_detail": False}),
    ("40 spp, camera detail", {"samples": 40, "indirect_detail": False}),
    ("48 spp, camera detail", {"samples": 48, "indirect_detail": False}),
    ("1024 spp, adaptive 0.01 (BlenderProc-like)", {"samples": 1024, "adaptive_threshold": 0.01}),
]
# The grid varies the render defaults, where Cycles denoises and bounce rays see every detail;
# default.yaml's guide network and the configs' indirect_detail are rows of it.
GRID_BASE = ("render.denoise_prefilter_quality=null", "render.indirect_detail=true")
TINY_GRID = [g for g in GRID if g[0] in ("1 spp", "8 spp, no denoiser")]


SOURCES = ("procedural", *FIXTURES)


def _frames(cfg, count: int, sources=SOURCES):
    """(name, scene spec, camera) of the benchmark's frames: camera 0 of the first scenes of ``sources``
    (a config's pick is made on the frames of the models it renders)."""
    from datagen.assets.library import resolve_manifest
    from datagen.record import hdr_pools
    from datagen.scene.sample import SceneFailed, sample_scene

    configs = [("procedural", cfg)] if "procedural" in sources else []
    for name, folder in FIXTURES.items():
        if name in sources and folder.is_dir():
            real = cfg.model_copy(deep=True)
            real.assets = real.assets.model_copy(update={"source": "partnet", "partnet_dir": str(folder)})
            configs.append((name, real))
    picks = [("procedural", "trainval", 0), ("procedural", "test", 0), ("partnet", "trainval", 0),
             ("partnet", "test", 0), ("partnet", "trainval", 1), ("procedural", "trainval", 1),
             ("partnet-more", "trainval", 0), ("partnet-more", "test", 0), ("procedural", "test", 1),
             ("procedural", "trainval", 2), ("partnet-more", "trainval", 1)]
    out = []
    for source, c in configs:
        man = resolve_manifest(c, progress=False)
        pools = hdr_pools(c, ["trainval", "test"])
        for src, split, index in picks:
            if src != source:
                continue
            try:
                spec = sample_scene(c, man, split, index, pools[split])
            except SceneFailed as e:  # e.g. no models of that split in a small library
                print(f"[quality] {source} {split} scene {index} left out: {e}")
                continue
            out.append((f"{source} {split} {index}", spec, spec.cameras[0]))
    order = {f"{s} {sp} {i}": k for k, (s, sp, i) in enumerate(picks)}
    return sorted(out, key=lambda f: order[f[0]])[:count]


def _with_render(spec, **settings):
    import copy

    s = copy.copy(spec)
    s.render = spec.render.model_copy(update=settings)
    return s


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a - b) ** 2))
    return 99.0 if mse == 0 else 10.0 * np.log10(1.0 / mse)


def converged_psnr(img: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray) -> float:
    """PSNR of ``img`` against the converged image, estimated from two references of independent noise.

    Scored against their mean, whose noise (variance a quarter of ``mean((ref_a - ref_b) ** 2)``)
    adds to the squared error and is taken off again; inf where what is left cannot be told from 0.
    """
    return _db(float(np.mean((img - (ref_a + ref_b) / 2) ** 2)) - reference_mse(ref_a, ref_b) / 2)


def reference_mse(ref_a: np.ndarray, ref_b: np.ndarray) -> float:
    """The squared error of one reference against the converged image: half that between two."""
    return float(np.mean((ref_a - ref_b) ** 2)) / 2


def _db(mse: float) -> float:
    """A mean squared error on [0, 1] images as PSNR; inf where it is not above 0."""
    return float("inf") if mse <= 0 else 10.0 * np.log10(1.0 / mse)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    from skimage.metrics import structural_similarity

    return float(structural_similarity(a, b, channel_axis=2, data_range=1.0))


def _render(session, spec, cam, log: Path, cameras: int = 1):
    """Camera ``cam`` of ``spec`` and the Cycles seconds per camera over the scene's first ``cameras``
    (so what the scene's later cameras reuse, with persistent data, is shared as in a run)."""
    from datagen.native import native_output

    with native_output(log):  # Blender's chatter
        session.build(spec)
        fr = session.render(cam)
        seconds = [fr.render_seconds] + [session.render(c).render_seconds for c in spec.cameras[1:cameras]]
    return fr, session.build_seconds, float(np.mean(seconds))


SECOND_SEED = 7919  # added to the camera's seed for the second reference of --reference-noise


def _reference(session, spec, cam, samples: int, cache: Path, log: Path, seed_offset: int = 0) -> np.ndarray:
    scene = {k: v for k, v in spec.to_json().items() if k != "render"}  # the reference ignores the grid's defaults
    ident = [scene, cam.id, samples] + ([seed_offset] if seed_offset else [])
    key = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:16]
    path = cache / f"{key}.npy"
    if path.is_file():
        return np.load(path)
    ref = _with_render(spec, samples=samples, adaptive_threshold=0.0, denoise=False, indirect_detail=True)
    fr, _, _ = _render(session, ref, dataclasses.replace(cam, seed=cam.seed + seed_offset), log)
    img = linear_to_srgb8(fr.rgb) / 255.0
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npy")
    np.save(tmp, img)
    tmp.replace(path)
    return img


def pareto(rows: list[dict]) -> list[dict]:
    """Rows no other row beats on end-to-end seconds and worst-frame PSNR at once."""
    def beats(o, r):
        return (o["seconds_end_to_end"] <= r["seconds_end_to_end"] and o["psnr_worst"] >= r["psnr_worst"]
                and (o["seconds_end_to_end"] < r["seconds_end_to_end"] or o["psnr_worst"] > r["psnr_worst"]))

    return [r for r in rows if not any(beats(o, r) for o in rows)]


def _crops(picture: Path, names, ref_imgs, chosen_imgs, cheap_imgs, labels) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(names), 3, figsize=(10.5, 2.2 * len(names)), squeeze=False)
    for k, name in enumerate(names):
        h, w = ref_imgs[k].shape[:2]
        y0, x0, ch, cw = h // 4, w // 3, h // 2, w // 3
        for j, (img, label) in enumerate(zip((ref_imgs[k], chosen_imgs[k], cheap_imgs[k]), labels)):
            ax = axes[k][j]
            ax.imshow(np.clip(img[y0:y0 + ch, x0:x0 + cw], 0, 1), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if k == 0:
                ax.set_title(label, fontsize=9)
            if j == 0:
                ax.set_ylabel(name, fontsize=8)
    fig.tight_layout()
    picture.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(picture, dpi=110, pil_kwargs={"quality": 85})
    plt.close(fig)


def markdown(rows: list[dict], front: list[dict], pick: dict | None, meta: dict) -> str:
    noise = meta.get("reference_psnr")
    lines = [f"Frames: {meta['frames']} ({', '.join(meta['names'])}) at {meta['width']}x{meta['height']}, "
             f"reference {meta['reference_samples']} samples without denoiser; {meta['cores']} CPU cores, Cycles on "
             f"{meta['device']}; seconds per camera over {meta['cameras']} camera(s) of each scene."
             + (" The references' own PSNR against the converged image: " + " ".join(f"{x:.2f}" for x in noise)
                + " dB." if noise else ""),
             "", "| setting | Cycles s/frame | end to end s/frame | PSNR mean | PSNR worst | SSIM mean | SSIM worst | "
             + ("PSNR worst vs converged | " if noise else "") + "front |",
             "|---|---|---|---|---|---|---|---|" + ("---|" if noise else "")]
    for r in sorted(rows, key=lambda r: r["seconds_end_to_end"]):
        mark = "pick" if pick is r else ("yes" if r in front else "")
        lines.append(f"| {r['setting']} | {r['seconds_render']:.2f} | {r['seconds_end_to_end']:.2f} | {r['psnr_mean']:.2f} | "
                     f"{r['psnr_worst']:.2f} | {r['ssim_mean']:.4f} | {r['ssim_worst']:.4f} | "
                     + (f"{r['psnr_converged_worst']:.2f} | " if noise else "") + f"{mark} |")
    return "\n".join(lines) + "\n"


def bench_quality(cache, base=(), frames: int = 4, reference_samples: int = 1024, scale: float = 1.0,
                  min_psnr: float = 37.0, grid=None, picture: str | None = None, table: str | None = None,
                  cameras: int = 1, sources=SOURCES, reference_noise: bool = False) -> dict:
    import os

    from datagen.config import load_config
    from datagen.export.writer import write_frame
    from datagen.render.blender import BlenderSession

    cfg = load_config(REPO / "configs" / "default.yaml", [*GRID_BASE, *base, *([f"cache_dir={cache}"] if cache else [])])
    if scale != 1.0:
        cfg.camera = cfg.camera.model_copy(update={"width": max(16, round(cfg.camera.width * scale)),
                                                   "height": max(9, round(cfg.camera.height * scale))})
    grid = grid or GRID
    cameras = max(1, min(cameras, cfg.camera.per_scene))
    todo = _frames(cfg, frames, sources)
    cores = len(os.sched_getaffinity(0))
    ref_cache = cfg.resolved_cache_dir() / "quality-references"
    session = BlenderSession(cfg.render.device, cfg.render.threads)
    names = [n for n, _, _ in todo]
    print(f"[quality] {len(todo)} frames ({', '.join(names)}) at {cfg.camera.width}x{cfg.camera.height}; "
          f"references {reference_samples} samples (cached in {ref_cache})", flush=True)
    t = time.perf_counter()
    log = Path(tempfile.gettempdir()) / f"datagen-quality-{os.getpid()}.log"
    refs = [_reference(session, spec, cam, reference_samples, ref_cache, log) for _, spec, cam in todo]
    refs_b = ref_psnr = None
    if reference_noise:
        refs_b = [_reference(session, spec, cam, reference_samples, ref_cache, log, SECOND_SEED) for _, spec, cam in todo]
        ref_psnr = [_db(reference_mse(a, b)) for a, b in zip(refs, refs_b)]
        print("[quality] the references' own PSNR against the converged image (from a second reference of another "
              "seed): " + " ".join(f"{x:.2f}" for x in ref_psnr), flush=True)
    print(f"[quality] references ready in {time.perf_counter() - t:.0f} s", flush=True)
    # settings run round-robin within each frame, so the machine's slow drift hits every setting alike
    acc = {label: {"p": [], "s": [], "tr": [], "te": [], "c": []} for label, _ in grid}
    images = {label: [] for label, _ in grid}
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, spec, cam) in enumerate(todo):
            for label, settings in grid:
                spec_k = _with_render(spec, **settings)
                fr, build, seconds = _render(session, spec_k, cam, log, cameras)
                t0 = time.perf_counter()
                write_frame(Path(tmp) / f"{k}", spec_k, cam, fr.rgb, fr.depth, fr.part)
                export = time.perf_counter() - t0
                img8 = linear_to_srgb8(fr.rgb)  # kept as 8 bits: a grid of full-size frames fits in memory
                images[label].append(img8)
                img = img8 / 255.0
                a = acc[label]
                a["p"].append(psnr(img, refs[k]))
                a["s"].append(ssim(img, refs[k]))
                if refs_b:
                    a["c"].append(converged_psnr(img, refs[k], refs_b[k]))
                a["tr"].append(seconds)
                a["te"].append(seconds + build / cfg.camera.per_scene + export)
            print(f"[quality] frame {k + 1}/{len(todo)} ({name}) done", flush=True)
    rows = []
    for label, settings in grid:
        a = acc[label]
        row = {"setting": label, "render": settings, "seconds_render": float(np.mean(a["tr"])),
               "seconds_end_to_end": float(np.mean(a["te"])), "psnr_mean": float(np.mean(a["p"])),
               "psnr_worst": float(np.min(a["p"])), "ssim_mean": float(np.mean(a["s"])),
               "ssim_worst": float(np.min(a["s"])), "psnr_frames": a["p"]}
        if a["c"]:
            row.update(psnr_converged_worst=float(np.min(a["c"])), psnr_converged_frames=a["c"])
        rows.append(row)
        print(f"[quality] {label:24s} {row['seconds_render']:6.2f} s Cycles, {row['seconds_end_to_end']:6.2f} s end to end; "
              f"PSNR {row['psnr_mean']:5.2f} mean, {row['psnr_worst']:5.2f} worst; SSIM {row['ssim_mean']:.4f} mean, "
              f"{row['ssim_worst']:.4f} worst; PSNR per frame " + " ".join(f"{x:.2f}" for x in a["p"])
              + ("; against the converged image " + " ".join(f"{x:.2f}" for x in a["c"]) if a["c"] else ""), flush=True)
    session.close()
    log.unlink(missing_ok=True)
    front = pareto(rows)
    ok = [r for r in rows if r["psnr_worst"] >= min_psnr]
    pick = min(ok, key=lambda r: r["seconds_end_to_end"]) if ok else None
    print("[quality] Pareto front (end-to-end seconds vs worst-frame PSNR): " +
          "; ".join(f"{r['setting']} {r['seconds_end_to_end']:.2f} s {r['psnr_worst']:.2f} dB"
                    for r in sorted(front, key=lambda r: r["seconds_end_to_end"])))
    if pick:
        print(f"[quality] pick: {pick['setting']} (fastest with the worst frame >= {min_psnr} dB): {pick['render']}")
    else:
        print(f"[quality] no setting reaches {min_psnr} dB on every frame")
    meta = {"frames": len(todo), "names": names, "width": cfg.camera.width, "height": cfg.camera.height,
            "reference_samples": reference_samples, "cores": cores, "cameras": cameras, "device": session.device,
            "reference_psnr": ref_psnr}
    if table:
        Path(table).write_text(markdown(rows, front, pick, meta))
        print(f"[quality] wrote {table}")
    if picture:
        cheap = min(rows, key=lambda r: r["seconds_end_to_end"])
        chosen = pick or max(rows, key=lambda r: r["psnr_worst"])
        _crops(Path(picture), names, refs, [i / 255.0 for i in images[chosen["setting"]]],
               [i / 255.0 for i in images[cheap["setting"]]],
               (f"reference, {reference_samples} spp", f"chosen: {chosen['setting']}", f"cheapest: {cheap['setting']}"))
        print(f"[quality] wrote {picture}")
    return {"meta": meta, "rows": rows, "front": [r["setting"] for r in front], "pick": pick and pick["setting"]}
