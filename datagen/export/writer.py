"""Write a rendered frame's files; scenes become visible only when complete.

A scene is written into ``<split>/.tmp-<scene_id>-<pid>/`` and renamed to
``<split>/<scene_id>/`` after its last frame, so a killed run never leaves a partial
scene where a reader (or ``--resume``) would take it for a finished one.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from ..scene.spec import SceneSpec, write_json
from .frame import frame_record, instance_mask
from .images import linear_to_srgb8, write_depth_exr, write_png

FRAME_FILES = ("rgb.png", "depth.exr", "instance.png", "part.png", "frame.json")
CHECK_FILE = "check.json"  # generate --check: the scene's deep validation


def write_frame(frame_dir: Path, spec: SceneSpec, cam, rgb: np.ndarray, depth: np.ndarray, part: np.ndarray,
                depth_mm_png: bool = False) -> dict:
    frame_dir.mkdir(parents=True, exist_ok=True)
    part16 = part.astype(np.uint16)
    write_png(frame_dir / "rgb.png", linear_to_srgb8(rgb))
    write_depth_exr(frame_dir / "depth.exr", depth)
    write_png(frame_dir / "instance.png", instance_mask(spec, part16))
    write_png(frame_dir / "part.png", part16)
    if depth_mm_png:
        write_png(frame_dir / "depth_mm.png", np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16))
    rec = frame_record(spec, cam, part16)
    write_json(frame_dir / "frame.json", rec)
    return rec


def scene_tmp_dir(split_dir: Path, scene_id: str) -> Path:
    return split_dir / f".tmp-{scene_id}-{os.getpid()}"


def finish_scene(tmp_dir: Path, final_dir: Path) -> None:
    if final_dir.exists():
        shutil.rmtree(tmp_dir, ignore_errors=True)
        return
    os.replace(tmp_dir, final_dir)


def clean_stale_tmp(split_dir: Path) -> int:
    """Remove temp folders a killed run left behind; returns how many."""
    n = 0
    if split_dir.exists():
        for d in split_dir.glob(".tmp-*"):
            shutil.rmtree(d, ignore_errors=True)
            n += 1
    return n
