"""``python -m benchmarks maps --data DATASET``: what the optional per-frame maps cost a frame.

Renders the first camera of the dataset's first scene alternately without and with Cycles'
normal pass, ``--rounds`` times each in one process (so both meet the same machine load; each round in the other order), and
times computing and writing the three maps; prints each as a share of the frame's render, in wall
seconds and in the process's CPU seconds (Cycles renders in it: a share that other work on the
machine leaves as it is, where wall time swings with it).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks maps", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a dataset (its first scene is re-rendered)")
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args(argv)
    from datagen.export.frame import frame_record
    from datagen.export.maps import coordinate_maps
    from datagen.fileio import write_map_exr
    from datagen.layout import MAP_DTYPES, iter_scenes
    from datagen.render.blender import BlenderSession
    from datagen.roots import Roots
    from datagen.scene.spec import SceneSpec

    root = Path(a.data)
    scenes = [sc for _, sc in iter_scenes(root)]
    if not scenes:
        p.error(f"--data {root}: no scenes there")
    spec = SceneSpec.read(scenes[0] / "scene.json", Roots.from_env(root))
    cam = spec.cameras[0]
    seconds = {False: [], True: []}
    cpu = {False: [], True: []}
    frames = {}
    for i in range(a.rounds):
        for normals in ((False, True) if i % 2 == 0 else (True, False)):  # neither always second
            session = BlenderSession("cpu", 0, None, normals=normals)
            session.build(spec)
            session.render(cam)  # warm: the scene's first render builds Cycles' BVH
            t, c = time.perf_counter(), time.process_time()
            frames[normals] = session.render(cam)
            seconds[normals].append(time.perf_counter() - t)
            cpu[normals].append(time.process_time() - c)
            session.close()
    frame = frames[True]
    part = frame.part.astype(np.uint16)
    record = frame_record(spec, cam, part)
    with tempfile.TemporaryDirectory() as tmp:
        t, c = time.perf_counter(), time.process_time()
        for _ in range(a.rounds):
            maps = coordinate_maps(frame.depth, np.asarray(cam.K), part, record, ("npcs", "naocs"))
            for name, m in {**maps, "normal": frame.normal}.items():
                write_map_exr(Path(tmp) / f"{name}.exr", m, MAP_DTYPES[name])
        write_s = (time.perf_counter() - t) / a.rounds
        write_cpu = (time.process_time() - c) / a.rounds
    print(f"[maps] {scenes[0].name} camera {cam.id}, {cam.width}x{cam.height}, medians of {a.rounds} alternated:")
    for unit, off, on, maps_s in (("wall", seconds[False], seconds[True], write_s),
                                  ("CPU", cpu[False], cpu[True], write_cpu)):
        off, on = float(np.median(off)), float(np.median(on))
        print(f"[maps]   {unit}: render {off:.3f} s without the normal pass, {on:.3f} s with "
              f"({100 * (on / off - 1):+.1f}%); the three maps computed and written {maps_s:.3f} s "
              f"({100 * maps_s / off:.1f}% of the render)")
    return 0
