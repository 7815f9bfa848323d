"""Where things are in a dataset folder (docs/FORMAT.md, "Layout"): the one place that knows.

    <out>/dataset.json
    <out>/assets/<asset_id>/asset.json, parts/<k>/{watertight.ply, occupancy.npz}
    <out>/<split>/<scene_id>/scene.json [check.json]
    <out>/<split>/<scene_id>/<frame_id>/{rgb.png, depth.exr, instance.png, part.png, frame.json}
        (frame_id: the camera's id, with s<k> after it for joint state k >= 1: config states)

A scene is written in ``<split>/.tmp-<scene_id>-<pid>/`` and renamed when complete, so
every folder a walk here returns is whole.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Iterator

SPLITS = ("trainval", "test")
DATASET_FILE = "dataset.json"
SCENE_FILE = "scene.json"
CHECK_FILE = "check.json"  # generate --check: the scene's deep validation
FRAME_FILES = ("rgb.png", "depth.exr", "instance.png", "part.png", "frame.json")
MAP_NAMES = ("normal", "npcs", "naocs")  # optional per-frame maps, <name>.exr (config maps)
# each map's channel type: a unit normal needs no float32 (half's 1e-3 is 0.06 degrees; half the disk),
# the coordinate maps keep it (half would be 0.25 mm on a metre-long part)
MAP_DTYPES = {"normal": "float16", "npcs": "float32", "naocs": "float32"}
FLOW_FILE, FLOW_VISIBLE_FILE = "flow.exr", "flow_visible.png"  # a frame with a next joint state (config states)
SENSOR_DEPTH_FILE = "depth_sensor.exr"  # config sensor: the depth an active stereo sensor measures
ASSETS_DIR = "assets"
TRAIN_LIST, VAL_LIST = "train.txt", "val.txt"  # trainval frames for training and for validation
LISTS = {"train": TRAIN_LIST, "val": VAL_LIST}
SCENE_TMP_PREFIX = ".tmp-"


def is_dataset(folder: str | Path) -> bool:
    """A folder holds a dataset when its dataset.json does (generate writes it first)."""
    return (Path(folder) / DATASET_FILE).is_file()


def scene_id(index: int) -> str:
    return f"{index:06d}"


def frame_id(index: int) -> str:
    return f"{index:02d}"


STATE_MARK = "s"  # a later joint state's frame of camera 03 at state 2: 03s2 (config states)


def frame_name(camera_id: str, state: int = 0) -> str:
    """The folder of a camera's frame at a joint state: the camera id at state 0 (so a one-state
    dataset is as before), ``<camera id>s<state>`` after."""
    return camera_id if state == 0 else f"{camera_id}{STATE_MARK}{state}"


def parse_frame_name(name: str) -> tuple[str, int] | None:
    """(camera id, state) of a frame folder's name, or None where it names no frame."""
    cam, mark, state = name.partition(STATE_MARK)
    if not cam.isdigit() or (mark and not (state.isdigit() and int(state) > 0 and str(int(state)) == state)):
        return None
    return cam, int(state) if mark else 0


def scene_frame_names(scene_json: dict) -> list[str]:
    """Every frame folder a scene.json promises: each camera at each of its states."""
    cams = [str(c["id"]) for c in scene_json.get("cameras", [])]
    return [frame_name(c, k) for k in range(1 + len(scene_json.get("states", []))) for c in cams]


def scene_dir(root: Path, split: str, index: int) -> Path:
    return Path(root) / split / scene_id(index)


def _numbered(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted((d for d in folder.iterdir() if d.is_dir() and d.name.isdigit()), key=lambda d: int(d.name))


def scenes(root: Path, split: str) -> list[Path]:
    """Finished scene folders of a split, in index order (temporary folders left out)."""
    return _numbered(Path(root) / split)


def iter_scenes(root: Path, splits=SPLITS) -> Iterator[tuple[str, Path]]:
    for split in splits:
        for d in scenes(root, split):
            yield split, d


def frames(scene: Path) -> list[Path]:
    """Frame folders of a scene folder, by state, then camera."""
    scene = Path(scene)
    if not scene.is_dir():
        return []
    named = [(parse_frame_name(d.name), d) for d in scene.iterdir() if d.is_dir()]
    return [d for key, d in sorted(((k, d) for k, d in named if k), key=lambda kd: (kd[0][1], int(kd[0][0])))]


def asset_dir(root: Path, asset_id: str) -> Path:
    return Path(root) / ASSETS_DIR / asset_id


def asset_part_dir(root: Path, asset_id: str, index: int) -> Path:
    return asset_dir(root, asset_id) / "parts" / str(index)


def scene_tmp_dir(split_dir: Path, sid: str) -> Path:
    return Path(split_dir) / f"{SCENE_TMP_PREFIX}{sid}-{os.getpid()}"


def clean_stale_tmp(split_dir: Path) -> int:
    """Remove scene folders a killed run left half-written; returns how many."""
    n = 0
    if Path(split_dir).exists():
        for d in Path(split_dir).glob(f"{SCENE_TMP_PREFIX}*"):
            shutil.rmtree(d, ignore_errors=True)
            n += 1
    return n
