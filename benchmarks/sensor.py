"""``python -m benchmarks sensor [--config C] [--scenes N] [--set KEY=VALUE] [--sweep]``: what the
sensor's depth costs a frame beside its colour render, or (``--sweep``) how the infrared render
settings move its error.

Generates N scenes of the config (default: the embedded default) with ``sensor.kind=stereo``
after a warm-up scene (procedural library, HDR maps and shapes cached), and prints, per frame,
Cycles' colour render and the sensor stage (two infrared renders, matching, alignment), measured
in the same run on the same frames. The bound of issue 46: the sensor stage takes at most as long
as the colour render. Also the sensor depth's valid share and inverse-depth error, from
``validate``'s check.

``--sweep`` generates the same scenes once for each row of ``SWEEP`` (docs/SENSOR.md's table of
render settings) and prints a table: the valid share, the median disparity error (the matched
disparity against the one the exact depth implies, fx x baseline x |1/z_sensor - 1/z|, pooled
over every pixel valid in both), the share within 0.5 px and the sensor stage's seconds a frame.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks sensor", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="config file (default: the embedded default)")
    p.add_argument("--scenes", type=int, default=1, help="trainval scenes measured")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    p.add_argument("--sweep", action="store_true", help="the render settings' table (SWEEP) instead of the cost")
    a = p.parse_args(argv)
    if a.scenes < 1:
        p.error("--scenes must be at least 1")
    over = ["sensor.kind=stereo", *a.set, "splits.test.scenes=0"]
    return _sweep(a.config, over, a.scenes) if a.sweep else _cost(a.config, over, a.scenes)


# docs/SENSOR.md's rows: (what the row is, its overrides on top of the sensor defaults)
SWEEP = [("projector pass 1 sample, ambient pass 1 sample at half the resolution (the default)", []),
         ("projector pass 4 samples", ["sensor.samples=4"]),
         ("ambient pass at the full resolution", ["sensor.ambient_scale=1"]),
         ("no ambient light (no ambient pass)", ["sensor.ambient=0"]),
         ("ambient light 0.3", ["sensor.ambient=0.3"]),
         ("1-pixel dots at 10%", ["sensor.dot_size=1", "sensor.dot_density=0.1"]),
         ("2-pixel dots at 30%", ["sensor.dot_size=2", "sensor.dot_density=0.3"]),
         ("2 bounces", ["sensor.bounces=2"]),
         ("denoised", ["sensor.denoise=true"])]


def _generate(config, over: list[str], scenes: int, tmp: Path, warm: bool = True):
    """A warm-up scene (library, HDR maps and shapes cached) unless ``warm`` is off, then the
    measured scenes: (config, run, its wall seconds)."""
    from datagen.config import load_config
    from datagen.pipeline import RunOptions, generate

    cfg = load_config(config, [*over, f"splits.trainval.scenes={scenes}"])
    if warm:
        generate(load_config(config, [*over, "splits.trainval.scenes=1", "seed=1"]), tmp / "warm",
                 RunOptions(progress=False))
    t = time.perf_counter()
    run = generate(cfg, tmp / "run", RunOptions(progress=False)).run
    return cfg, run, time.perf_counter() - t


def _cost(config, over: list[str], scenes: int) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        cfg, run, wall = _generate(config, over, scenes, Path(tmp))
        figures = _sensor_figures(Path(tmp) / "run")
    n, sec = run.frames, run.seconds
    rig, c = cfg.sensor.rig(), cfg.camera
    print(f"[sensor] {n} frames at {c.width}x{c.height}, {cfg.render.samples} samples; {cfg.sensor.preset} imagers "
          f"{rig.width}x{rig.height}, {cfg.sensor.samples} samples, {wall:.1f} s wall:")
    print(f"[sensor]   colour render (Cycles) {sec['render'] / n:.2f} s a frame")
    print(f"[sensor]   sensor stage (2 infrared renders, matching, alignment) {sec['sensor'] / n:.2f} s a frame: "
          f"{sec['sensor'] / max(sec['render'], 1e-9):.2f} of the colour render "
          f"({'within' if sec['sensor'] <= sec['render'] else 'OVER'} the bound 1.0)")
    print(f"[sensor]   valid {figures['valid'] * 100:.1f}% of the exact depth's pixels, median inverse-depth error "
          f"{figures['inverse_error']:.4f} /m (bound {figures['bound']:.4f})")
    return 0


def _sweep(config, over: list[str], scenes: int) -> int:
    rows = ["| infrared render | valid | median disparity error | within 0.5 px | sensor stage, s a frame |",
            "|---|---|---|---|---|"]
    for i, (label, settings) in enumerate(SWEEP):
        with tempfile.TemporaryDirectory() as tmp:
            cfg, run, _ = _generate(config, [*over, *settings], scenes, Path(tmp), warm=i == 0)
            d = _disparity_errors(Path(tmp) / "run", cfg.sensor.rig())
        rows.append(f"| {label} | {d['valid'] * 100:.0f}% | {d['median']:.2f} px | {d['within'] * 100:.0f}% | "
                    f"{run.seconds['sensor'] / run.frames:.2f} |")
        print(f"[sensor] {rows[-1]}", flush=True)
    c = cfg.camera
    print(f"[sensor] {run.frames} frames at {c.width}x{c.height}; {cfg.sensor.preset} imagers "
          f"{cfg.sensor.rig().width}x{cfg.sensor.rig().height}:")
    print("\n".join(rows))
    return 0


def _disparity_errors(root: Path, rig) -> dict:
    """Pooled over the frames: the valid share and the disparity error where both depths are."""
    import numpy as np

    from datagen.io import Dataset

    ds, errs, valid, exact = Dataset(root), [], 0, 0
    for ref in ds.frames():
        frame = ds.load(ref)
        z, zs = frame.depth, frame.sensor_depth()
        both = (z > 0) & (zs > 0)
        valid, exact = valid + int(both.sum()), exact + int((z > 0).sum())
        errs.append(rig.fx * rig.preset.baseline * np.abs(1.0 / zs[both] - 1.0 / z[both]))
    e = np.concatenate(errs)
    return {"valid": valid / max(exact, 1), "median": float(np.median(e)) if e.size else float("nan"),
            "within": float((e < 0.5).mean()) if e.size else 0.0}


def _sensor_figures(root: Path) -> dict:
    """Means over the frames of validate's sensor figures."""
    import numpy as np

    from datagen.io import Dataset
    from datagen.layout import SCENE_FILE
    from datagen.roots import Roots
    from datagen.scene.spec import SceneSpec
    from datagen.validate.checks import Report
    from datagen.validate.sensor import check_sensor_depth

    ds, got, specs = Dataset(root), [], {}
    for ref in ds.frames():
        if ref.path.parent not in specs:
            specs[ref.path.parent] = SceneSpec.read(ref.path.parent / SCENE_FILE, Roots.from_env(root), strict=False)
        spec = specs[ref.path.parent]
        got.append(check_sensor_depth(ref.path, ds.load(ref).depth, spec.sensor, Report(), str(ref.path)))
    errs = [g["inverse_error"] for g in got if g and g["inverse_error"] is not None]
    rig = spec.sensor.rig()
    return {"valid": float(np.mean([g["valid"] for g in got])), "inverse_error": float(np.median(errs)),
            "bound": rig.preset.inverse_depth_bound(rig.width)}
