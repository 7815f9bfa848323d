"""``scene.json``: every random decision of a scene, enough to re-render its frames.

The render stage reads only this. Matrices are 4x4 lists; ``world`` is y-up with the
floor at y = 0; cameras are OpenCV (x right, y down, z forward).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pydantic import ValidationError

from ..articulation.instance import InstanceSpec
from ..assets.lighting import HdrMap
from ..assets.textures import MaterialSpec
from ..config import RenderConfig
from ..sensors import SensorConfig
from ..fileio import JsonFileError, read_json_object, read_problem, write_json
from ..roots import RootError, Roots
from ..visibility.raycast import Visibility

SCENE_FORMAT = "datagen-scene/2"  # 2: files as root references (roots.py), OpenCV pixel centres
READABLE_FORMATS = ("datagen-scene/1", SCENE_FORMAT)


# A render key a scene.json lacks was written before the key existed: read it as what Cycles did
# then (Cycles' automatic world map, its tabulated Sobol sequence), so the file re-renders the same
# frames. Keys whose default is Blender's own need no entry.
RENDER_BEFORE_KEYS = {"world_map_resolution": 0, "sampling_pattern": "tabulated_sobol"}


class SceneFileError(ValueError):
    """A scene.json that cannot be read, in one line naming the file and what is wrong."""


@dataclass
class CameraSpec:
    id: str
    world_from_camera: list
    K: list
    width: int
    height: int
    seed: int = 0
    visibility: dict[int, Visibility] = field(default_factory=dict)  # by instance id

    def to_json(self) -> dict:
        return {"id": self.id, "world_from_camera": self.world_from_camera, "K": self.K, "width": self.width,
                "height": self.height, "seed": self.seed,
                "visibility": {str(k): v.to_json() for k, v in self.visibility.items()}}

    @classmethod
    def from_json(cls, d: dict) -> "CameraSpec":
        return cls(d["id"], d["world_from_camera"], d["K"], d["width"], d["height"], d.get("seed", 0),
                   {int(k): Visibility.from_json(v) for k, v in d.get("visibility", {}).items()})


def _material_json(m: MaterialSpec | None) -> dict:
    return m.to_json() if m is not None else {}


@dataclass
class RoomSpec:
    x: list  # [x0, x1]
    z: list  # [z0, z1]
    height: float
    floor_material: MaterialSpec | None = None  # None: the render stage's plain default
    wall_material: MaterialSpec | None = None

    def to_json(self) -> dict:
        return {"x": self.x, "z": self.z, "height": self.height, "floor_material": _material_json(self.floor_material),
                "wall_material": _material_json(self.wall_material)}

    @classmethod
    def from_json(cls, d: dict) -> "RoomSpec":
        return cls(d["x"], d["z"], d["height"], MaterialSpec.from_json(d.get("floor_material")),
                   MaterialSpec.from_json(d.get("wall_material")))


@dataclass
class PartMaterials:
    """The randomized materials of one part (trainval): its surfaces, and any glass in it."""

    surface: MaterialSpec
    glass: MaterialSpec

    def to_json(self) -> dict:
        return {"surface": self.surface.to_json(), "glass": self.glass.to_json()}

    @classmethod
    def from_json(cls, d: dict) -> "PartMaterials":
        return cls(MaterialSpec.from_json(d["surface"]), MaterialSpec.from_json(d["glass"]))


@dataclass
class AreaLight:
    """A ceiling lamp: an area light facing the floor (world frame, watts, linear RGB)."""

    position: list
    size: float
    power: float
    color: list

    def to_json(self) -> dict:
        return {"position": self.position, "size": self.size, "power": self.power, "color": self.color}


@dataclass
class LightingSpec:
    hdr: HdrMap | None = None  # environment map, rotated about the vertical by ``rotation``
    rotation: float = 0.0
    strength: float = 1.0
    area_light: AreaLight | None = None

    def to_json(self) -> dict:
        d = {"hdr": self.hdr.to_json() if self.hdr else None, "rotation": self.rotation, "strength": self.strength}
        if self.area_light is not None:
            d["area_light"] = self.area_light.to_json()
        return d

    @classmethod
    def from_json(cls, d: dict) -> "LightingSpec":
        a = d.get("area_light")
        return cls(HdrMap.from_json(d["hdr"]) if d.get("hdr") else None, d.get("rotation", 0.0), d.get("strength", 1.0),
                   AreaLight(**a) if a else None)


@dataclass
class SamplingLog:
    """How a scene came to be (scene.json's ``log``): attempts, rejections by reason, the models
    skipped and why, and the device that rendered it."""

    attempts: int = 0
    placement_rejections: int = 0
    camera_rejections: dict[str, int] = field(default_factory=dict)
    cameras_sampled: int = 0
    failures: list[str] = field(default_factory=list)
    skipped_models: dict[str, str] = field(default_factory=dict)
    state_resamples: int = 0
    device: str | None = None

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "device" or v is not None}

    @classmethod
    def from_json(cls, d: dict) -> "SamplingLog":
        return cls(**{k: v for k, v in d.items() if k in cls.__dataclass_fields__})


@dataclass
class StateSpec:
    """A later joint state of the scene (config ``states``; scene.json's ``states[k - 1]`` for
    state k): every part's joint state by "instance/part index", what each camera sees then (by
    camera id), and each part's world-frame rigid motion from the state before (by scene-wide
    part id: a point x of the part at state k - 1 is ``T @ x`` at state k)."""

    joints: dict[str, float]
    visibility: dict[str, dict[int, Visibility]] = field(default_factory=dict)
    from_previous: dict[int, list] = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"joints": {k: float(v) for k, v in self.joints.items()},
                "visibility": {c: {str(i): v.to_json() for i, v in d.items()} for c, d in self.visibility.items()},
                "from_previous": {str(k): v for k, v in self.from_previous.items()}}

    @classmethod
    def from_json(cls, d: dict) -> "StateSpec":
        vis = {c: {int(i): Visibility.from_json(v) for i, v in vd.items()} for c, vd in d.get("visibility", {}).items()}
        return cls({k: float(v) for k, v in d["joints"].items()}, vis,
                   {int(k): v for k, v in d.get("from_previous", {}).items()})


@dataclass
class SceneSpec:
    split: str
    index: int
    seed: int
    attempt: int
    room: RoomSpec
    instances: list[InstanceSpec]
    cameras: list[CameraSpec] = field(default_factory=list)
    part_materials: dict[str, PartMaterials] = field(default_factory=dict)  # "inst/part"; empty = original
    lighting: LightingSpec = field(default_factory=LightingSpec)
    render: RenderConfig = field(default_factory=RenderConfig)
    log: SamplingLog = field(default_factory=SamplingLog)
    states: list[StateSpec] = field(default_factory=list)  # states 1 .. K - 1 (config states); state 0 is the rest
    sensor: SensorConfig | None = None  # config sensor where it is on: every frame's depth_sensor.exr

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
            "part_materials": {k: v.to_json() for k, v in self.part_materials.items()},
            "lighting": self.lighting.to_json(),
            "cameras": [c.to_json() for c in self.cameras],
            "render": self.render.output_json(),
            "log": self.log.to_json(),
            **({"states": [st.to_json() for st in self.states]} if self.states else {}),
            **({"sensor": self.sensor.model_dump(mode="json")} if self.sensor is not None else {}),
        }

    @classmethod
    def from_json(cls, d: dict) -> "SceneSpec":
        if d.get("format") not in READABLE_FORMATS:
            raise ValueError(f"field 'format' is {d.get('format')!r}, expected one of {READABLE_FORMATS}")
        return cls(d["split"], d["index"], d["seed"], d["attempt"], RoomSpec.from_json(d["room"]),
                   [InstanceSpec.from_json(i) for i in d["instances"]], [CameraSpec.from_json(c) for c in d["cameras"]],
                   {k: PartMaterials.from_json(v) for k, v in d.get("part_materials", {}).items()},
                   LightingSpec.from_json(d.get("lighting", {})),
                   RenderConfig.model_validate({**RENDER_BEFORE_KEYS, **d.get("render", {})}),
                   SamplingLog.from_json(d.get("log", {})), [StateSpec.from_json(st) for st in d.get("states", [])],
                   SensorConfig.model_validate(d["sensor"]) if d.get("sensor") else None)

    def write(self, path: str | Path, roots: Roots) -> None:
        """scene.json with every file given as a root reference, never an absolute path."""
        write_json(path, map_files(self.to_json(), roots.ref))

    @classmethod
    def read(cls, path: str | Path, roots: Roots, strict: bool = True) -> "SceneSpec":
        """A scene.json with its file references resolved against ``roots`` (format 1 holds
        absolute paths: kept as they are). ``strict`` False keeps a reference whose root is
        not set here as it is, for readers that can do without the file. A file that is not a
        scene raises SceneFileError naming the file and the field."""
        path = Path(path)
        try:
            d = read_json_object(path)
        except JsonFileError as e:
            raise SceneFileError(str(e)) from None

        def resolve(ref):
            try:
                return roots.resolve(ref)
            except RootError:
                if strict:
                    raise
                return ref

        try:
            return cls.from_json(map_files(d, resolve))
        except RootError:
            raise
        except KeyError as e:
            raise SceneFileError(f"{path}: {read_problem(e)}") from None
        except ValidationError as e:
            err = e.errors()[0]
            section = "sensor" if e.title == SensorConfig.__name__ else "render"
            key = ".".join(str(k) for k in (section, *err["loc"]))
            raise SceneFileError(f"{path}: field {key!r}: {err['msg']}") from None
        except (TypeError, ValueError, AttributeError, IndexError) as e:
            raise SceneFileError(f"{path}: {e}") from None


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
