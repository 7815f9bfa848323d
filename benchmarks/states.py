"""``python -m benchmarks states [--scenes N] [--states K]``: what a scene's later joint states cost.

Generates the same scenes of the default config (or ``--config``) with ``states=1`` and with
``states=K`` in one process after a warm-up run (procedural library, HDR maps, shapes cached), and
prints each run's wall time and Cycles time. The bound of issue 45: K states take at most K times
one state's render time plus 10% for everything else (1.1 K x one state's Cycles seconds: the
scene's sampling, build, shapes are shared; flow, maps and export come per frame).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def _run(cfg, out: Path) -> tuple[float, float, int]:
    from datagen.pipeline import RunOptions, generate

    t = time.perf_counter()
    run = generate(cfg, out, RunOptions(progress=False)).run
    return time.perf_counter() - t, run.seconds["render"], run.frames


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks states", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="config file (default: the embedded default)")
    p.add_argument("--scenes", type=int, default=2, help="trainval scenes of each run")
    p.add_argument("--states", type=int, default=3, help="K of the second run")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides for both runs")
    a = p.parse_args(argv)
    if a.states < 2 or a.scenes < 1:
        p.error("--states must be at least 2 and --scenes at least 1")
    from datagen.config import load_config

    base = [*a.set, f"splits.trainval.scenes={a.scenes}", "splits.test.scenes=0"]
    cfg = {k: load_config(a.config, [*base, f"states={k}"]) for k in (1, a.states)}
    with tempfile.TemporaryDirectory() as tmp:
        _run(load_config(a.config, [*a.set, "splits.trainval.scenes=1", "splits.test.scenes=0"]), Path(tmp) / "warm")
        got = {k: _run(c, Path(tmp) / f"k{k}") for k, c in cfg.items()}
    (w1, r1, f1), (wk, rk, fk) = got[1], got[a.states]
    bound = 1.1 * a.states * r1
    c = cfg[1].camera
    print(f"[states] {a.scenes} scenes at {c.width}x{c.height}, {cfg[1].render.samples} samples, warm caches:")
    print(f"[states]   states=1: {f1} frames, {w1:.1f} s wall, Cycles {r1:.1f} s, everything else {w1 - r1:.1f} s")
    print(f"[states]   states={a.states}: {fk} frames, {wk:.1f} s wall, Cycles {rk:.1f} s, everything else "
          f"{wk - rk:.1f} s ({(wk - rk) / max(w1 - r1, 1e-9):.2f}x one state's)")
    print(f"[states]   bound 1.1 x {a.states} x one state's Cycles: {bound:.1f} s; "
          f"{'within it' if wk <= bound else 'OVER it'} ({wk / bound:.2f} of it)")
    return 0
