"""``scene.json``: every random decision of a scene, enough to re-render its frames.

The render stage reads only this. Matrices are 4x4 lists; ``world`` is y-up with the
floor at y = 0; cameras are OpenCV (x right, y down, z forward).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..articulation.instance import InstanceSpec
from ..roots import RootError, Roots

SCENE_FORMAT = "datagen-scene/2"  # 2: files as root references (roots.py), OpenCV pixel centres
READABLE_FORMATS = ("datagen-scene/1", SCENE_FORMAT)


@dataclass
class CameraSpec:
    id: str
    world_from_camera: list
    K: list
    width: int
    height: int
    seed: int = 0
    visibility: dict = field(default_factory=dict)  # instance id (str) -> numbers

    def to_json(self) -> dict:
        return {"id": self.id, "world_from_camera": self.world_from_camera, "K": self.K, "width": self.width,
                "height": self.height, "seed": self.seed, "visibility": self.visibility}

    @classmethod
    def from_json(cls, d: dict) -> "CameraSpec":
        return cls(d["id"], d["world_from_camera"], d["K"], d["width"], d["height"], d.get("seed", 0),
                   d.get("visibility", {}))


@dataclass
class RoomSpec:
    x: list  # [x0, x1]
    z: list  # [z0, z1]
    height: float
    floor_material: dict = field(default_factory=dict)
    wall_material: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"x": self.x, "z": self.z, "height": self.height, "floor_material": self.floor_material,
                "wall_material": self.wall_material}

    @classmethod
    def from_json(cls, d: dict) -> "RoomSpec":
        return cls(d["x"], d["z"], d["height"], d.get("floor_material", {}), d.get("wall_material", {}))


@dataclass
class SceneSpec:
    split: str
    index: int
    seed: int
    attempt: int
    room: RoomSpec
    instances: list[InstanceSpec]
    cameras: list[CameraSpec] = field(default_factory=list)
    part_materials: dict = field(default_factory=dict)  # "inst/part" -> material spec; empty = original
    lighting: dict = field(default_factory=dict)
    render: dict = field(default_factory=dict)
    log: dict = field(default_factory=dict)

    @property
    def scene_id(self) -> str:
        return f"{self.index:06d}"

    def part_ids(self) -> dict[tuple[int, int], int]:
        """(instance id, part index) -> scene-wide part id, 1-based, fixed for all frames."""
        out, k = {}, 0
        for inst in self.instances:
            for p in inst.parts:
                k += 1
                out[(inst.id, p.index)] = k
        return out

    def to_json(self) -> dict:
        return {
            "format": SCENE_FORMAT,
            "split": self.split,
            "scene_id": self.scene_id,
            "index": self.index,
            "seed": self.seed,
            "attempt": self.attempt,
            "room": self.room.to_json(),
            "instances": [i.to_json() for i in self.instances],
            "part_materials": self.part_materials,
            "lighting": self.lighting,
            "cameras": [c.to_json() for c in self.cameras],
            "render": self.render,
            "log": self.log,
        }

    @classmethod
    def from_json(cls, d: dict) -> "SceneSpec":
        if d.get("format") not in READABLE_FORMATS:
            raise ValueError(f"scene.json: field 'format' is {d.get('format')!r}, expected one of {READABLE_FORMATS}")
        return cls(d["split"], d["index"], d["seed"], d["attempt"], RoomSpec.from_json(d["room"]),
                   [InstanceSpec.from_json(i) for i in d["instances"]], [CameraSpec.from_json(c) for c in d["cameras"]],
                   d.get("part_materials", {}), d.get("lighting", {}), d.get("render", {}), d.get("log", {}))

    def write(self, path: str | Path, roots: Roots) -> None:
        """scene.json with every file given as a root reference, never an absolute path."""
        write_json(path, map_files(self.to_json(), roots.ref))

    @classmethod
    def read(cls, path: str | Path, roots: Roots, strict: bool = True) -> "SceneSpec":
        """A scene.json with its file references resolved against ``roots`` (format 1 holds
        absolute paths: kept as they are). ``strict`` False keeps a reference whose root is
        not set here as it is, for readers that can do without the file."""
        d = json.loads(Path(path).read_text())

        def resolve(ref):
            try:
                return roots.resolve(ref)
            except RootError:
                if strict:
                    raise
                return ref

        return cls.from_json(map_files(d, resolve))


def map_files(d: dict, fn) -> dict:
    """A copy of a scene's JSON with ``fn`` applied to every file it names: meshes, the HDR
    map, texture maps."""
    d = json.loads(json.dumps(d))

    def material(m):
        if m and "maps" in m:
            m["maps"] = {k: fn(v) for k, v in m["maps"].items()}

    for inst in d["instances"]:
        for p in inst["parts"]:
            for v in p["visuals"]:
                v["mesh"] = fn(v["mesh"])
    if d.get("lighting", {}).get("hdr"):
        d["lighting"]["hdr"]["path"] = fn(d["lighting"]["hdr"]["path"])
    material(d["room"].get("floor_material"))
    material(d["room"].get("wall_material"))
    for choice in d.get("part_materials", {}).values():
        material(choice.get("surface"))
        material(choice.get("glass"))
    return d


def _default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serializable: {type(o)}")


def write_json(path: str | Path, data, indent: int | None = 1) -> None:
    """Write JSON atomically (temp file + rename) so readers never see half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=indent, default=_default))
    os.replace(tmp, path)
