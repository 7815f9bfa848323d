"""Read a generated dataset: frames into numpy arrays and small dataclasses.

    ds = Dataset("data/default")
    for ref in ds.frames("test"):
        f = ds.load(ref)          # Frame: rgb, depth, instance, part, K, parts, instances
        pts = f.points()          # camera-frame point cloud of valid depth pixels

The format is docs/FORMAT.md; where the files lie is ``datagen.layout``. The box contract
(``BOX_CORNER_SIGNS``, ``box_corners``, ``BOX_EDGES``) is defined here, once, for the generator
and every reader. ``OutputLock`` (from ``datagen.fileio``) is here for the consumers that write
folders of their own (``refmodel``'s trainers), since they take nothing else of ``datagen``;
``FileError`` too, what a damaged occupancy.npz or frame list raises (``FrameError``: a frame);
and ``datagen.settings``' YAML file reader and dotted overrides, which a consumer's own config
reads the same way (``ConfigError``, ``read_mapping``, ``apply_override``); the labels'
vocabulary, ``CATEGORIES`` and ``FRAME_JOINT_TYPES``, in the order a reader numbers them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import layout
from .categories import CATEGORIES, FRAME_JOINT_TYPES  # noqa: F401 (the vocabulary of a frame's labels: re-exported)
from .fileio import FileError, OutputLock, OutputLocked  # noqa: F401 (the lock and the file error: re-exported)
from .fileio import read_depth_exr, read_json, read_json_object, read_png, read_problem
from .layout import DATASET_FILE, MAP_NAMES, SPLITS
from .layout import is_dataset  # noqa: F401 (a consumer's test of a folder: re-exported)
from .settings import ConfigError, apply_override, read_mapping  # noqa: F401 (a consumer's config reader: re-exported)
from .geometry import backproject, depth_normals

# A box (c, R, s): corner k is c + R diag(s) BOX_CORNER_SIGNS[k], the signs in binary xyz order
# (corner k has x, y, z = bits 2, 1, 0 of k); BOX_EDGES joins the corners one axis apart.
BOX_CORNER_SIGNS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], dtype=np.float64) - 0.5
BOX_EDGES = tuple((a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1)


def box_corners(center, rotation, size) -> np.ndarray:
    """Corners (..., 8, 3) of boxes with centres (..., 3), rotations (..., 3, 3) and sizes (..., 3)."""
    c, R, s = np.asarray(center, float), np.asarray(rotation, float), np.asarray(size, float)
    return c[..., None, :] + (BOX_CORNER_SIGNS * s[..., None, :]) @ np.swapaxes(R, -1, -2)


@dataclass
class Box:
    center: np.ndarray
    rotation: np.ndarray
    size: np.ndarray

    @classmethod
    def from_json(cls, d: dict) -> "Box":
        return cls(np.asarray(d["center"], float), np.asarray(d["rotation"], float), np.asarray(d["size"], float))


@dataclass
class FrameJoint:
    type: str
    axis: np.ndarray
    origin: np.ndarray
    state: float
    state_max: float

    @classmethod
    def from_json(cls, d: dict) -> "FrameJoint":
        return cls(d["type"], np.asarray(d["axis"], float), np.asarray(d["origin"], float), float(d["state"]),
                   float(d["state_max"]))


@dataclass
class FramePart:
    id: int
    instance: int
    name: str
    box: Box
    box_closed: Box
    joint: FrameJoint
    asset: str
    pixels: int
    raw: dict = field(repr=False, default_factory=dict)

    @classmethod
    def from_json(cls, d: dict) -> "FramePart":
        return cls(d["id"], d["instance"], d["name"], Box.from_json(d["box"]), Box.from_json(d["box_closed"]),
                   FrameJoint.from_json(d["joint"]), d["asset"], int(d.get("pixels", 0)), d)


@dataclass
class FrameInstance:
    id: int
    category: str
    asset: str
    flip: bool
    scale: np.ndarray
    visible_fraction: float
    truncated_fraction: float
    ignored: bool
    parts: list[int]
    raw: dict = field(repr=False, default_factory=dict)

    @classmethod
    def from_json(cls, d: dict) -> "FrameInstance":
        return cls(d["id"], d["category"], d["asset"], bool(d["flip"]), np.asarray(d["scale"], float),
                   float(d["visible_fraction"]), float(d["truncated_fraction"]), bool(d["ignored"]), list(d["parts"]), d)


@dataclass
class FrameRef:
    split: str
    scene: str
    frame: str
    path: Path


@dataclass
class Frame:
    ref: FrameRef
    rgb: np.ndarray  # HxWx3 uint8 sRGB
    depth: np.ndarray  # HxW float32 z-depth, 0 = invalid
    instance: np.ndarray  # HxW uint8
    part: np.ndarray  # HxW uint16
    K: np.ndarray
    world_from_camera: np.ndarray
    instances: list[FrameInstance]
    parts: list[FramePart]
    meta: dict

    def points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Camera-frame points (N x 3) of valid depth pixels, optionally within ``mask``."""
        return self.lift(mask=mask)[0]

    def lift(self, depth: np.ndarray | None = None, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Points (N x 3, camera frame) of the pixels with depth > 0 (of ``depth``, e.g. a noisy
        copy, else the frame's) inside ``mask``, and their (row, column) pixel indices (N x 2)."""
        depth = self.depth if depth is None else depth
        valid = depth > 0
        if mask is not None:
            valid &= mask
        v, u = np.nonzero(valid)
        return backproject(depth, self.K)[v, u], np.stack([v, u], 1)

    def normals(self, depth: np.ndarray | None = None) -> np.ndarray:
        """Unit surface normals (HxWx3, camera frame) of ``depth`` (else the frame's), turned to the
        camera, 0 where a pixel's neighbours lack depth: what a depth sensor alone gives (the
        rendered ``normal`` map, where the dataset has it, is the shading's)."""
        return depth_normals(self.depth if depth is None else depth, self.K)

    def map(self, name: str) -> np.ndarray:
        """A per-pixel map of the frame (config ``maps``, docs/FORMAT.md): ``normal`` (unit normals),
        ``npcs`` or ``naocs``, HxWx3 float32 in the camera frame or the named space, 0 off the
        objects. FrameError where the frame has none (its dataset was made without it)."""
        from .fileio import read_map_exr

        path = self.ref.path / f"{name}.exr"
        if name not in MAP_NAMES:
            raise FrameError(f"{path}: no map {name!r}; the maps are {', '.join(MAP_NAMES)}")
        return _optional_file(path, read_map_exr, f"the dataset was generated without maps: [{name}]")

    def sensor_depth(self) -> np.ndarray:
        """depth_sensor.exr (config ``sensor``, docs/SENSOR.md): the depth an active stereo sensor
        measures, HxW float32 z-depth in the colour camera's frame, 0 where it gives none.
        FrameError where the frame has none (its dataset was made without a sensor)."""
        from .fileio import read_depth_exr
        from .layout import SENSOR_DEPTH_FILE

        return _optional_file(self.ref.path / SENSOR_DEPTH_FILE, read_depth_exr,
                              "the dataset was generated with sensor.kind: none")

    @property
    def state(self) -> int:
        """The joint state the frame shows (config states; 0 in a one-state dataset)."""
        return frame_state(self.meta)

    def flow(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Motion into the same camera's frame at the next joint state (docs/FORMAT.md, "Joint
        states"): scene flow HxWx3 (m, camera frame), optical flow HxWx2 (px), and the mask of
        pixels seen there. FrameError where the frame has no next state."""
        from .fileio import read_exr, read_png
        from .layout import FLOW_FILE, FLOW_VISIBLE_FILE

        path = self.ref.path / FLOW_FILE
        if not path.is_file():
            raise FrameError(f"{path}: missing (a frame of the last joint state, or of a dataset with states: 1)")
        try:
            ch = read_exr(path)
            return (np.stack([np.asarray(ch[c], np.float32) for c in "XYZ"], -1),
                    np.stack([np.asarray(ch[c], np.float32) for c in "UV"], -1),
                    read_png(self.ref.path / FLOW_VISIBLE_FILE) > 0)
        except (OSError, ValueError, RuntimeError, KeyError) as e:
            raise FrameError(f"{path}: {read_problem(e)}") from None

    @property
    def up(self) -> np.ndarray:
        """The floor normal (world +y) in the camera frame."""
        return self.world_from_camera[1, :3].copy()

    def part_by_id(self, pid: int) -> FramePart:
        for p in self.parts:
            if p.id == pid:
                return p
        raise KeyError(pid)


class Dataset:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        f = self.root / DATASET_FILE
        self.info = read_json_object(f) if f.exists() else {}

    def scenes(self, split: str) -> list[Path]:
        return layout.scenes(self.root, split)

    def frames(self, split: str | None = None) -> list[FrameRef]:
        """Frames of a split (``trainval``, ``test``), of a list (``train``, ``val``: train.txt
        and val.txt, the paper's training subset of trainval and the rest), or of all."""
        if split in layout.LISTS:
            return self.listed(split)
        out = []
        for s in ([split] if split else SPLITS):
            for sc in self.scenes(s):
                out += [FrameRef(s, sc.name, fr.name, fr) for fr in layout.frames(sc)]
        return out

    def listed(self, name: str) -> list[FrameRef]:
        f = self.root / layout.LISTS[name]
        if not f.exists():  # a dataset older than its lists: every trainval frame trains
            return self.frames("trainval") if name == "train" else []
        return self.from_list(f)

    def from_list(self, path: str | Path) -> list[FrameRef]:
        """The frames a list file names (train.txt's format, anywhere: a subset chosen elsewhere)."""
        return [FrameRef(*entry.split("/"), self.root / entry) for entry in read_frame_list(Path(path))]

    def load(self, ref: FrameRef | str | Path) -> Frame:
        return load_frame(ref.path if isinstance(ref, FrameRef) else Path(ref), ref if isinstance(ref, FrameRef) else None)

    def asset(self, asset_id: str) -> dict:
        return read_json(layout.asset_dir(self.root, asset_id) / "asset.json")

    def part_shape_path(self, part: FramePart, name: str = "occupancy.npz") -> Path:
        """A part's shape file: ``part.asset`` is ``<asset_id>/parts/<index>``."""
        asset_id, _, index = part.asset.split("/")
        return layout.asset_part_dir(self.root, asset_id, int(index)) / name


def read_frame_list(path: Path) -> list[str]:
    """A frame list's entries (train.txt, val.txt: ``<split>/<scene>/<frame>``, one a line);
    FileError naming the line where one is not."""
    try:
        text = Path(path).read_text()
    except UnicodeDecodeError:
        raise FileError(path, "not UTF-8 text") from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        for entry in line.split():
            split, *rest = entry.split("/")
            if split not in SPLITS or len(rest) != 2 or not all(rest):
                raise FileError(path, f"line {n}: {entry!r} is not <split>/<scene>/<frame>")
            out.append(entry)
    return out


@dataclass
class Occupancy:
    """A part's occupancy samples (docs/FORMAT.md, occupancy.npz), in normalized part space:
    ``x_asset = loc + scale * points``. ``kind``: 0 uniform in the unit cube, 1 and 2 near the
    surface (the first N/2, then N/4 each)."""

    points: np.ndarray  # (N, 3) float16, as stored
    occupied: np.ndarray  # (N,) bool
    kind: np.ndarray  # (N,) uint8
    loc: np.ndarray | None = None
    scale: np.ndarray | None = None


def occupancy_counts(n: int) -> list[int]:
    """Samples per kind (uniform, wide, narrow) of an occupancy.npz of n, in the order they come."""
    return [n // 2, n // 4, n - n // 2 - n // 4]


def load_occupancy(path: str | Path) -> Occupancy:
    """A part's occupancy.npz; FileError naming it where it cannot be read (files written before
    ``kind`` was stored get the sampler's order)."""
    try:
        with np.load(path) as z:
            pts = z["points"]
            n = int(z["count"]) if "count" in z else len(pts)
            kind = z["kind"] if "kind" in z else np.repeat(np.arange(3, dtype=np.uint8), occupancy_counts(n))
            return Occupancy(pts, np.unpackbits(z["occupancies"])[:n].astype(bool), kind,
                             z["loc"] if "loc" in z else None, z["scale"] if "scale" in z else None)
    except Exception as e:  # a damaged zip or array raises any of a dozen types
        raise FileError(Path(path), read_problem(e)) from None


def frame_state(meta: dict) -> int:
    """The joint state a frame.json is at (0 where it names none: a one-state scene)."""
    return int((meta.get("state") or {}).get("index", 0))


def camera_K(meta: dict) -> np.ndarray:
    """K of a frame.json in OpenCV's pixel convention (integer coordinates are pixel centres).

    Format 1 put pixel centres at +0.5 (cx = W/2); the same camera in OpenCV's convention
    has its principal point half a pixel lower."""
    K = np.asarray(meta["camera"]["K"], dtype=np.float64)
    if meta.get("format") == "datagen-frame/1":
        K = K.copy()
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
    return K


def _optional_file(path: Path, read, why_missing: str) -> np.ndarray:
    """A file only some datasets have, read; FrameError naming it where it is absent or damaged."""
    if not path.is_file():
        raise FrameError(f"{path}: missing ({why_missing})")
    try:
        return read(path)
    except (OSError, ValueError, RuntimeError) as e:
        raise FrameError(f"{path}: {read_problem(e)}") from None


class FrameError(ValueError):
    """A frame whose files cannot be read, in one line naming the file and what is wrong."""


def load_frame(path: str | Path, ref: FrameRef | None = None) -> Frame:
    """One frame's images and labels; FrameError names the file that cannot be read."""
    path = Path(path)
    try:
        meta = read_json_object(path / "frame.json")
        cam = meta["camera"]
        labels = (camera_K(meta), np.asarray(cam["world_from_camera"], float),
                  [FrameInstance.from_json(i) for i in meta["instances"]], [FramePart.from_json(p) for p in meta["parts"]])
    except (OSError, KeyError, TypeError, ValueError, AttributeError) as e:  # JsonFileError is a ValueError
        raise FrameError(f"{path / 'frame.json'}: {read_problem(e)}") from None
    ref = ref or FrameRef(meta.get("split", ""), meta.get("scene", path.parent.name), meta.get("frame", path.name), path)
    images = {}
    for name, read in (("rgb.png", read_png), ("depth.exr", read_depth_exr), ("instance.png", read_png),
                       ("part.png", read_png)):
        try:
            images[name] = read(path / name)
        except (OSError, ValueError, RuntimeError) as e:
            raise FrameError(f"{path / name}: {read_problem(e)}") from None
    return Frame(ref, images["rgb.png"], images["depth.exr"], images["instance.png"],
                 images["part.png"].astype(np.uint16), *labels, meta)
