"""Material pools: a PBR texture library folder, or families of procedural shaders.

A material is a ``MaterialSpec`` the render stage turns into a node tree: its ``family``
and parameters. With a library (ambientCG-style folders, each with a colour map and
optional roughness and normal maps) materials reference image files; without one they
are procedural (wood, painted metal, brushed steel, plastic, laminate for parts; wood
floor, tiles, concrete, carpet, paint, plaster for rooms). Pool entries are keyed by
split, so trainval and test never share a material.
"""
from __future__ import annotations

import os

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..seeding import rng as make_rng
from ..colour import cct_rgb
from .splits import split_of

PART_FAMILIES = ("wood", "painted_metal", "brushed_steel", "plastic", "laminate")
FLOOR_FAMILIES = ("wood_floor", "tiles", "concrete", "carpet")
WALL_FAMILIES = ("paint", "plaster", "tiles")
ROOM_FAMILIES = set(FLOOR_FAMILIES) | set(WALL_FAMILIES)
MAP_KEYS = {"color": ("color", "albedo", "diffuse", "basecolor"), "roughness": ("roughness",),
            "normal": ("normalgl", "normal")}


def _color(rng, family: str) -> list:
    if family in ("wood", "wood_floor"):
        base = np.array(rng.choice([[0.45, 0.28, 0.15], [0.65, 0.48, 0.3], [0.3, 0.18, 0.1], [0.78, 0.62, 0.42]]))
        return (base * rng.uniform(0.85, 1.15)).clip(0, 1).tolist()
    if family in ("brushed_steel",):
        g = rng.uniform(0.5, 0.85)
        return [g, g, g * rng.uniform(0.97, 1.03)]
    if family in ("paint", "plaster"):
        c = cct_rgb(rng.uniform(3000, 9000)) * rng.uniform(0.5, 0.9)
        return (c / max(1.0, c.max())).clip(0, 1).tolist()
    if rng.random() < 0.3:
        return [float(rng.uniform(0.7, 0.95))] * 3
    c = rng.uniform(0.05, 0.95, 3)
    if family in ROOM_FAMILIES:  # rooms: muted colours, as real floors and walls are
        g = c.mean()
        c = g + rng.uniform(0.1, 0.45) * (c - g)
    return c.clip(0, 1).tolist()


@dataclass
class MaterialSpec:
    """A material the render stage builds as a node tree: a ``family`` and its parameters.

    Unset parameters (None) take ``DEFAULTS``, the one place they are defined; ``maps``
    (texture family) names image files by role: color, roughness, normal."""

    id: str | None = None
    family: str = "paint"
    color: list | None = None
    color2: list | None = None
    roughness: float | None = None
    scale: float | None = None
    bump: float | None = None
    rotation: float | None = None
    metallic: float | None = None
    ior: float | None = None
    maps: dict | None = None

    DEFAULTS = {"color": [0.8, 0.8, 0.8], "roughness": 0.5, "scale": 4.0, "bump": 0.1, "rotation": 0.0,
                "metallic": 0.0, "ior": 1.45}

    def get(self, name: str):
        v = getattr(self, name)
        if v is None and name == "color2":
            return self.get("color")
        return self.DEFAULTS.get(name) if v is None else v

    def to_json(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if v is not None}

    @classmethod
    def from_json(cls, d: dict | None) -> "MaterialSpec | None":
        return cls(**d) if d else None


def procedural_material(family: str, rng: np.random.Generator, mid: str) -> MaterialSpec:
    m = MaterialSpec(mid, family, _color(rng, family), _color(rng, family), float(rng.uniform(0.15, 0.85)),
                     float(rng.uniform(2.0, 12.0)), float(rng.uniform(0.0, 0.3)), float(rng.uniform(0, np.pi)))
    if family == "brushed_steel":
        m.metallic, m.roughness = 1.0, float(rng.uniform(0.2, 0.45))
    elif family == "painted_metal":
        m.metallic = float(rng.uniform(0.0, 0.3))
    else:
        m.metallic = 0.0
    return m


def glass_material(rng: np.random.Generator, mid: str) -> MaterialSpec:
    tint = (1 - rng.uniform(0, 0.15, 3)).tolist()
    return MaterialSpec(mid, "glass", tint, roughness=float(rng.uniform(0.0, 0.1)), ior=1.45)


def library_sets(folder: str) -> list[dict]:
    """Texture sets of a folder: one sub-folder per material with *_Color.* and friends."""
    out = []
    for d in sorted(p for p in Path(folder).expanduser().iterdir() if p.is_dir()):
        maps = {}
        for f in sorted(d.iterdir()):
            if f.suffix.lower() not in (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff"):
                continue
            tag = f.stem.lower().rsplit("_", 1)[-1]
            for key, names in MAP_KEYS.items():
                if tag in names and key not in maps:
                    maps[key] = os.path.abspath(f)
        if "color" in maps:
            out.append({"name": d.name, **maps})
    if not out:
        raise FileNotFoundError(f"materials.library {folder!r} holds no texture sets (sub-folders with a *_Color map)")
    return out


class MaterialPool:
    """The materials a split may use, drawn by index so choices are reproducible."""

    def __init__(self, split: str, library: str | None = None, size: int = 256, room_size: int = 256):
        self.split = split
        self.size = size
        self.room_size = room_size
        self.sets = None
        if library:
            self.sets = [s for s in library_sets(library) if split_of(s["name"]) == split]
            if not self.sets:
                raise FileNotFoundError(f"materials.library {library!r} has no texture sets for split {split!r}")

    def _entry(self, kind: str, families, rng: np.random.Generator) -> MaterialSpec:
        size = self.size if kind == "part" else self.room_size
        if self.sets is not None:
            s = self.sets[int(rng.integers(len(self.sets)))]
            return MaterialSpec(f"tex-{s['name']}", "texture", scale=float(rng.uniform(1.0, 4.0)),
                                rotation=float(rng.uniform(0, np.pi)), maps={k: v for k, v in s.items() if k != "name"})
        k = int(rng.integers(size))
        family = families[k % len(families)]
        return procedural_material(family, make_rng(0, "material", kind, self.split, k), f"{kind}-{self.split}-{k:04d}")

    def part(self, rng) -> MaterialSpec:
        return self._entry("part", PART_FAMILIES, rng)

    def floor(self, rng) -> MaterialSpec:
        return self._entry("floor", FLOOR_FAMILIES, rng)

    def wall(self, rng) -> MaterialSpec:
        return self._entry("wall", WALL_FAMILIES, rng)

    def glass(self, rng) -> MaterialSpec:
        k = int(rng.integers(64))
        return glass_material(make_rng(0, "material", "glass", self.split, k), f"glass-{self.split}-{k:02d}")
