"""Write a rendered frame's files; scenes become visible only when complete.

A scene is written into ``<split>/.tmp-<scene_id>-<pid>/`` and renamed to
``<split>/<scene_id>/`` after its last frame, so a killed run never leaves a partial
scene where a reader (or ``--resume``) would take it for a finished one.
"""
from __future__ import annotations

import os
import shutil
from functools import partial
from pathlib import Path

import numpy as np

from ..faults import checkpoint
from ..fileio import write_depth_exr, write_exr, write_json, write_map_exr, write_png
from ..layout import FLOW_FILE, FLOW_VISIBLE_FILE, MAP_DTYPES, MAP_NAMES, SENSOR_DEPTH_FILE
from ..scene.spec import SceneSpec
from .flow import FrameFlow
from .frame import frame_record, instance_mask
from .images import linear_to_srgb8
from .maps import coordinate_maps



def write_frame(frame_dir: Path, spec: SceneSpec, cam, rgb: np.ndarray, depth: np.ndarray, part: np.ndarray, *,
                depth_mm_png: bool = False, maps: tuple[str, ...] = (), normal: np.ndarray | None = None,
                state: dict | None = None) -> dict:
    """The frame's files; ``maps`` (config ``maps``) adds normal.exr (``normal``, the render's)
    and the coordinate maps computed here from the depth and labels; ``state`` (a scene of
    several joint states) goes into frame.json as its ``state``."""
    frame_dir.mkdir(parents=True, exist_ok=True)
    part16 = part.astype(np.uint16)
    rec = frame_record(spec, cam, part16)
    if state is not None:
        rec["state"] = state
    files = [("rgb.png", write_png, linear_to_srgb8(rgb)), ("depth.exr", write_depth_exr, depth),
             ("instance.png", write_png, instance_mask(spec, part16)), ("part.png", write_png, part16)]
    if depth_mm_png:
        files.append(("depth_mm.png", write_png, np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)))
    computed = {**coordinate_maps(depth, np.asarray(cam.K), part16, rec, maps),
                **({"normal": normal} if "normal" in maps else {})}
    files += [(f"{name}.exr", partial(write_map_exr, dtype=MAP_DTYPES[name]), computed[name])
              for name in MAP_NAMES if name in computed]
    for name, write, data in files:
        write(frame_dir / name, data)
        checkpoint("frame_file")
    write_json(frame_dir / "frame.json", rec)
    checkpoint("frame_file")
    return rec


def write_sensor_depth(frame_dir: Path, depth: np.ndarray) -> None:
    """depth_sensor.exr (config ``sensor``): the sensor's depth in the colour camera, 0 = none."""
    write_depth_exr(frame_dir / SENSOR_DEPTH_FILE, depth)
    checkpoint("frame_file")


def write_flow(frame_dir: Path, flow: FrameFlow) -> None:
    """A frame's motion into the same camera's frame at the next state: flow.exr (scene flow
    X, Y, Z in metres, optical flow U, V in pixels) and flow_visible.png (1 where seen there)."""
    write_exr(frame_dir / FLOW_FILE, flow.channels())
    checkpoint("frame_file")
    write_png(frame_dir / FLOW_VISIBLE_FILE, flow.visible.astype(np.uint8))
    checkpoint("frame_file")


def finish_scene(tmp_dir: Path, final_dir: Path) -> None:
    """Move a complete scene into place (a scene some other worker finished first is kept)."""
    if final_dir.exists():
        shutil.rmtree(tmp_dir, ignore_errors=True)
        return
    os.replace(tmp_dir, final_dir)
