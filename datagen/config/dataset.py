"""The whole config, and what a dataset records of it (dataset.json's ``config``).

Which keys a dataset records and which it may differ in when resumed or merged live here, beside
the model, so that a new key can be added without changing the bytes of old datasets.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Literal, Optional

from pydantic import Field, field_validator, model_validator

from ..sensors import SensorConfig
from ..settings import ConfigError
from .sections import (AssetsConfig, AugmentConfig, CameraConfig, LightingConfig, MaterialsConfig,
                       RUNTIME_KEYS, RenderConfig, SceneConfig, ShapeConfig, SplitConfig, VisibilityConfig, _Strict,
                       known_splits)

MAX_STATES = 16  # config states: more frames of one scene than its cameras' worth would be another scene

# Keys whose default changed after datasets were written without them: absent from a dataset's
# recorded config, each reads as the value those datasets were made with (``as_recorded``), so an
# old dataset validates and resumes as it was made.
RECORDED_DEFAULTS = {"maps": []}

# Dotted keys (``*``: every key of that mapping) written to a dataset's config only where they
# differ from this (Config.to_json): a one-state dataset's dataset.json is byte for byte what it
# was before ``states`` existed, and a split without its own ``cameras`` what it was before that.
SILENT_DEFAULTS = {"states": 1, "sensor": SensorConfig().model_dump(mode="json"), "splits.*.cameras": None}

PATH_KEYS = ("cache_dir", "assets.partnet_dir", "assets.manifest", "assets.reference", "materials.library",
             "lighting.hdr_dir")


class Config(_Strict):
    seed: int = Field(0, ge=0, le=2**63 - 1)
    name: str = "dataset"
    splits: dict[str, SplitConfig] = Field(
        default_factory=lambda: {"trainval": SplitConfig(scenes=6), "test": SplitConfig(scenes=2)}
    )
    workers: int = Field(1, ge=1, le=256)
    cache_dir: Optional[str] = None
    assets: AssetsConfig = AssetsConfig()
    augment: AugmentConfig = AugmentConfig()
    scene: SceneConfig = SceneConfig()
    camera: CameraConfig = CameraConfig()
    visibility: VisibilityConfig = VisibilityConfig()
    render: RenderConfig = RenderConfig()
    materials: MaterialsConfig = MaterialsConfig()
    lighting: LightingConfig = LightingConfig()
    shape: ShapeConfig = ShapeConfig()
    states: int = Field(1, ge=1, le=MAX_STATES, description=(
        "joint states a scene is rendered at (docs/FORMAT.md, 'Joint states'): 1 as ever; K > 1 renders every "
        "camera again at K - 1 later states, each articulated instance moved, with scene flow between them"))
    sensor: SensorConfig = Field(default_factory=SensorConfig, description=(
        "a depth sensor beside the exact depth (docs/SENSOR.md): kind none (default) or stereo"))
    maps: list[Literal["normal", "npcs", "naocs"]] = Field(
        default_factory=lambda: ["normal", "npcs", "naocs"], description=(
        "per-pixel maps a frame gets (docs/FORMAT.md; [] for none): normal.exr (surface normals, camera frame), "
        "npcs.exr (normalized part space), naocs.exr (normalized object space at the closed state)"))

    @field_validator("maps")
    @classmethod
    def _maps(cls, v):
        if len(set(v)) != len(v):
            raise ValueError(f"a map named twice in {v}")
        return v

    @field_validator("splits")
    @classmethod
    def _splits(cls, v):
        known_splits(v)
        return v

    @model_validator(mode="after")
    def _pools(self):
        for split in self.splits:
            if split not in self.lighting.pool:
                raise ValueError(f"lighting.pool has no entry for split {split!r}")
        return self

    def resolved_cache_dir(self) -> Path:
        d = Path(self.cache_dir or os.environ.get("DATAGEN_CACHE") or "~/.cache/datagen").expanduser()
        if d.exists() and not d.is_dir():
            raise ConfigError(f"config error: cache_dir {str(d)!r} is not a folder (cache_dir, --cache-dir or DATAGEN_CACHE)")
        return d

    def to_json(self) -> dict:
        """The config as JSON; keys at the value that adds nothing (``SILENT_DEFAULTS``) left out, so
        a dataset that uses none of them records the config it recorded before they existed."""
        d = json.loads(self.model_dump_json())
        for dotted, v in SILENT_DEFAULTS.items():
            for node, k in slots(d, dotted):
                if node[k] == v:
                    del node[k]
        return d

    def cameras_per_scene(self, split: str) -> int:
        """The cameras a scene of ``split`` gets: its own ``cameras``, else ``camera.per_scene``."""
        s = self.splits.get(split)
        return s.cameras if s is not None and s.cameras is not None else self.camera.per_scene

    def portable_json(self) -> dict:
        """The config with absolute folder paths left out (null): a dataset names no path of
        the machine that made it; those folders are named roots there (roots.py)."""
        d = self.to_json()
        for dotted in PATH_KEYS:
            for node, k in slots(d, dotted):
                if node[k] and os.path.isabs(os.path.expanduser(node[k])):
                    node[k] = None
        return d

    def identity_json(self) -> dict:
        """What a dataset's files depend on: the portable config without ``RUNTIME_KEYS``."""
        return without_runtime_keys(self.portable_json())

    def identity_hash(self) -> str:
        """A short hash of ``identity_json`` (dataset.json's ``config_hash``)."""
        import hashlib

        return hashlib.sha256(json.dumps(self.identity_json(), sort_keys=True).encode()).hexdigest()[:16]


def slots(d: dict, dotted: str) -> list[tuple[dict, str]]:
    """(mapping, key) for every place in ``d`` that a dotted key names (``*``: every key of that
    mapping); a key that is absent names none. The one walk of SILENT_DEFAULTS, PATH_KEYS and
    RUNTIME_KEYS."""
    *head, last = dotted.split(".")
    nodes = [d]
    for part in head:
        nodes = [n[k] for n in nodes for k in (list(n) if part == "*" else [part]) if isinstance(n.get(k), dict)]
    return [(n, k) for n in nodes for k in (list(n) if last == "*" else [last]) if k in n]


def without_runtime_keys(d: dict) -> dict:
    d = json.loads(json.dumps(d))
    for dotted in RUNTIME_KEYS:
        for node, k in slots(d, dotted):
            del node[k]
    return d


def first_difference(a, b, prefix: str = "") -> tuple[str, object, object] | None:
    """The first dotted key (in ``a``'s order, then ``b``'s) whose values differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return f"{prefix}{k}", a.get(k, "<unset>"), b.get(k, "<unset>")
            d = first_difference(a[k], b[k], f"{prefix}{k}.")
            if d is not None:
                return d
        return None
    return None if a == b else (prefix.rstrip("."), a, b)


def as_recorded(d: dict) -> dict:
    """A dataset's recorded config (dataset.json) with ``RECORDED_DEFAULTS`` filled in where absent."""
    return {**json.loads(json.dumps(RECORDED_DEFAULTS)), **d} if isinstance(d, dict) else d
