"""``datagen export paris DATASET --out DIR``: PARIS's layout (3dlg-hcvc/paris,
datasets/blender_paris.py and preprocess.py), from a dataset made with ``states: K > 1``.

Per instance, ``DIR/<split>/<scene>_<instance>/`` for the first pair of consecutive joint
states in which exactly one of its articulated parts moved (PARIS learns one moving part; an
instance with none such is skipped and counted):

- ``start/`` and ``end/``: ``camera_{train,val,test}.json`` (``K`` and, per view, the 4x4
  camera-to-world matrix in PARIS's convention: Blender's z-up world, OpenGL camera axes) and
  ``{train,val,test}/<view>.png``, RGBA: the frame's colour, alpha 255 on the instance's pixels
  and 0 elsewhere. Every camera of the scene is a view of each split (the scene has no held-out
  cameras; a user choosing some edits the json files).
- ``trans.json``: as PARIS's preprocess.py writes it, ``input`` (``joint_id``: the part index,
  ``motion``: type ``rotate`` in degrees or ``translate`` in metres, [start, end]) and
  ``trans_info`` (``axis``: ``o`` a point on it and ``d`` its unit direction in the z-up world;
  ``rotate`` or ``translate``: ``l`` the start state, ``r`` the end state, from closed; ``type``).
  The moving part at the end state is the part at the start rotated by ``r - l`` degrees about
  ``d`` through ``o`` (right-hand rule), or translated by ``r - l`` metres along ``d``.

PARIS puts the principal point at the image centre and takes one focal length: a dataset whose
K has either otherwise is refused.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fileio import read_json_object, write_json, write_png
from ..geometry import BLENDER_FROM_WORLD, CV_FROM_GL
from ..io import Dataset, Frame, camera_K
from .ditto import load_states, moved_parts, multi_state_scenes

PARIS_SPLITS = ("train", "val", "test")


@dataclass
class ParisReport:
    written: list[Path] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)


def paris_c2w(frame: Frame) -> np.ndarray:
    """The frame's camera-to-world matrix as PARIS reads it."""
    return BLENDER_FROM_WORLD @ frame.world_from_camera @ CV_FROM_GL


def rgba(frame: Frame, inst: int) -> np.ndarray:
    alpha = np.where(frame.instance == inst, 255, 0).astype(np.uint8)
    return np.concatenate([frame.rgb, alpha[..., None]], -1)


def trans_json(start: Frame, end: Frame, part) -> dict:
    W = BLENDER_FROM_WORLD @ start.world_from_camera
    o = (W[:3, :3] @ part.joint.origin + W[:3, 3]).tolist()
    d = (W[:3, :3] @ part.joint.axis).tolist()
    a, b = part.joint.state, end.part_by_id(part.id).joint.state
    kind = "rotate" if part.joint.type == "revolute" else "translate"
    l, r = (float(np.degrees(a)), float(np.degrees(b))) if kind == "rotate" else (float(a), float(b))
    index = int(part.raw.get("index", 0))
    motion = {"type": kind, "rotate": [l, r] if kind == "rotate" else [0.0, 0.0],
              "translate": [l, r] if kind == "translate" else [0.0, 0.0]}
    return {"input": {"joint_id": index, "motion": motion},
            "trans_info": {"axis": {"o": o, "d": d}, kind: {"l": l, "r": r}, "type": kind}}


def check_K(ref) -> None:
    """Refuses a frame whose K PARIS cannot read (read from its frame.json alone)."""
    meta = read_json_object(ref.path / "frame.json")
    K, W, H = camera_K(meta), meta["camera"]["width"], meta["camera"]["height"]
    if abs(K[0, 0] - K[1, 1]) > 1e-6 * K[0, 0] or abs(K[0, 2] - (W - 1) / 2) > 1e-6 or abs(K[1, 2] - (H - 1) / 2) > 1e-6:
        raise ValueError(f"{ref.path}/frame.json: camera.K {K.tolist()} has two focal lengths or an "
                         "off-centre principal point, which PARIS cannot read")


def write_state(folder: Path, frames: list[Frame], inst: int) -> list[Path]:
    cams = {"K": frames[0].K.tolist(), **{f"{n:04d}": paris_c2w(f).tolist() for n, f in enumerate(frames)}}
    out = []
    for split in PARIS_SPLITS:
        (folder / split).mkdir(parents=True, exist_ok=True)
        for n, f in enumerate(frames):
            write_png(folder / split / f"{n:04d}.png", rgba(f, inst))
        write_json(folder / f"camera_{split}.json", cams)
        out.append(folder / f"camera_{split}.json")
    return out


def export_paris(data: str | Path, out: str | Path) -> ParisReport:
    """Every instance's PARIS folder (module docstring); ValueError where the dataset has no
    joint states or a K PARIS cannot read."""
    ds, out = Dataset(data), Path(out)
    rep = ParisReport()
    scenes = multi_state_scenes(ds, data)
    for states in scenes.values():  # before anything is written: each state's first frame.json
        for refs in states.values():
            check_K(refs[0])
    for (split, scene), refs in sorted(scenes.items()):
        states = load_states(ds, refs)
        for inst in (i.id for i in states[0][0].instances):
            pair = next(((k, moved[0]) for k in sorted(states)[:-1] if k + 1 in states
                         for moved in [moved_parts(states[k][0], states[k + 1][0], inst)] if len(moved) == 1), None)
            if pair is None:
                why = "no pair of states with one moved part"
                rep.skipped[why] = rep.skipped.get(why, 0) + 1
                continue
            k, part = pair
            folder = out / split / f"{scene}_{inst}"
            for name, frames in (("start", states[k]), ("end", states[k + 1])):
                rep.written += write_state(folder / name, frames, inst)
            write_json(folder / "trans.json", trans_json(states[k][0], states[k + 1][0], part))
            rep.written.append(folder / "trans.json")
    return rep
