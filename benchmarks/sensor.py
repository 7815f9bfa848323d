"""``python -m benchmarks sensor [--config C] [--scenes N] [--set KEY=VALUE]``: what the sensor's
depth costs a frame beside its colour render.

Generates N scenes of the config (default: the embedded default) with ``sensor.kind=stereo``
after a warm-up scene (procedural library, HDR maps and shapes cached), and prints, per frame,
Cycles' colour render and the sensor stage (two infrared renders, matching, alignment), measured
in the same run on the same frames. The bound of issue 46: the sensor stage takes at most as long
as the colour render. Also the sensor depth's valid share and inverse-depth error, from
``validate``'s check.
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
    a = p.parse_args(argv)
    if a.scenes < 1:
        p.error("--scenes must be at least 1")
    from datagen.config import load_config
    from datagen.pipeline import RunOptions, generate

    over = ["sensor.kind=stereo", *a.set, "splits.test.scenes=0"]
    cfg = load_config(a.config, [*over, f"splits.trainval.scenes={a.scenes}"])
    with tempfile.TemporaryDirectory() as tmp:
        generate(load_config(a.config, [*over, "splits.trainval.scenes=1", "seed=1"]), Path(tmp) / "warm",
                 RunOptions(progress=False))
        t = time.perf_counter()
        run = generate(cfg, Path(tmp) / "run", RunOptions(progress=False)).run
        wall = time.perf_counter() - t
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
