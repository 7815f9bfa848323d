"""``python -m benchmarks unions [--unions N] [--meshes M] [--subdivisions S]``: why ``refmodel
eval`` scores shapes in worker processes (refmodel/evaluate.py, ``shape_values``).

An instance's shape score unions its part meshes with trimesh's manifold engine. This makes N
unions of M overlapping spheres in a row (default 14 of subdivision 5, 20,480 faces each: an
instance's parts, each of a 32^3 part mesh's size) after one warm-up union, first in this
process, then in spawned workers that a fresh one replaces every ``FRAMES_PER_WORKER`` tasks, as
eval does, and prints the resident memory each way keeps: what the process holds after the
unions, less what it held before, per union (allocator reuse makes it noisy: use N of 20 or
more). With manifold3d 4.0 (the registries' only version) the first way grows by megabytes a
union (eval's predicted part meshes: about 36 MB, which a 60-frame eval multiplied into 11 GB);
the second gives it back when each worker ends.
"""
from __future__ import annotations

import argparse
import gc

from .generator import rss_mb


def main(argv=None) -> int:
    from datagen.cli.args import at_least

    p = argparse.ArgumentParser(prog="python -m benchmarks unions", description=__doc__.split("\n\n")[0])
    p.add_argument("--unions", type=at_least(1), default=20, help="unions measured each way")
    p.add_argument("--meshes", type=at_least(2), default=14, help="meshes in one union")
    p.add_argument("--subdivisions", type=at_least(1), default=5, help="icosphere subdivisions of each mesh")
    a = p.parse_args(argv)
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from refmodel.evaluate import FRAMES_PER_WORKER

    make_unions(1, a.meshes, a.subdivisions)  # the engine's one-time allocations
    before = rss_mb()[0]
    make_unions(a.unions, a.meshes, a.subdivisions)
    inside = (rss_mb()[0] - before) / a.unions
    print(f"[unions] {a.unions} unions of {a.meshes} {20 * 4 ** a.subdivisions}-face spheres in this process: "
          f"{inside:.1f} MB kept a union ({rss_mb()[0]:.0f} MB resident)")
    before = rss_mb()[0]
    with ProcessPoolExecutor(1, multiprocessing.get_context("spawn"), max_tasks_per_child=FRAMES_PER_WORKER) as pool:
        # one task at a time, as eval submits its frames: Python 3.11's executor can hang when a
        # worker retires (max_tasks_per_child) with tasks still queued
        worker_peak = max(pool.submit(make_unions, 1, a.meshes, a.subdivisions).result() for _ in range(a.unions))
    print(f"[unions] the same in workers replaced every {FRAMES_PER_WORKER} tasks: this process "
          f"{(rss_mb()[0] - before) / a.unions:+.1f} MB a union; a worker at most {worker_peak:.0f} MB resident")
    return 0


def make_unions(n: int, meshes: int, subdivisions: int) -> float:
    """``n`` unions of ``meshes`` unit spheres 0.3 apart in a row, each result dropped; the
    resident MB after."""
    import trimesh

    for _ in range(n):
        spheres = [trimesh.creation.icosphere(subdivisions=subdivisions) for _ in range(meshes)]
        for i, s in enumerate(spheres):
            s.apply_translation([0.3 * i, 0.0, 0.0])
        trimesh.boolean.union(spheres, engine="manifold")
        gc.collect()
    return rss_mb()[0]

