"""``python -m benchmarks maps --data DATASET``: what the optional per-frame maps cost a frame.

Renders the first camera of the dataset's first scene alternately without and with Cycles'
normal pass, ``--rounds`` times each in one process (so both meet the same machine load), and
times computing and writing the three maps; prints each as a share of the frame's render.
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
    from datagen.layout import iter_scenes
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
    for _ in range(a.rounds):
        for normals in (False, True):
            session = BlenderSession("cpu", 0, None, normals=normals)
            session.build(spec)
            session.render(cam)  # warm: the scene's first render builds Cycles' BVH
            t = time.perf_counter()
            frame = session.render(cam)
            seconds[normals].append(time.perf_counter() - t)
            session.close()
    part = frame.part.astype(np.uint16)
    record = frame_record(spec, cam, part)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        for _ in range(a.rounds):
            maps = coordinate_maps(frame.depth, np.asarray(cam.K), part, record, ("npcs", "naocs"))
            for name, m in {**maps, "normal": frame.normal}.items():
                write_map_exr(Path(tmp) / f"{name}.exr", m)
        write_s = (time.perf_counter() - t) / a.rounds
    off, on = float(np.median(seconds[False])), float(np.median(seconds[True]))
    print(f"[maps] {scenes[0].name} camera {cam.id}, {cam.width}x{cam.height}: render {off:.3f} s without the normal "
          f"pass, {on:.3f} s with ({100 * (on / off - 1):+.1f}%, medians of {a.rounds} alternated); the three maps "
          f"computed and written {write_s:.3f} s ({100 * write_s / off:.1f}% of the render)")
    return 0
