"""Resolve the configured asset source into a manifest, building or indexing on first use."""
from __future__ import annotations

import json
import logging
import os
import shutil
from functools import lru_cache
from pathlib import Path

from ..config import Config
from ..fileio import atomic_dir
from ..roots import Roots
from .loader import load_model
from .urdf import model_checksum
from .manifest import Manifest, index_models
from .model import ArticulatedModel, AssetError
from .procedural import GENERATOR_VERSION, build_library

log = logging.getLogger("datagen")


def procedural_dir(cfg: Config) -> Path:
    p = cfg.assets.procedural
    return cfg.resolved_cache_dir() / "procedural" / f"v{GENERATOR_VERSION}-seed{p.seed}-n{p.per_category}"


def ensure_procedural(cfg: Config, progress: bool = True) -> Manifest:
    """The default procedural set, built once into the cache and reused."""
    d = procedural_dir(cfg)
    man_path = d / "manifest.json"
    if man_path.exists():
        man = Manifest.read(man_path)
        damaged = [e.id for e in man.models if model_checksum(man.model_dir(e)) != e.checksum]
        if not damaged:
            return man
        log.warning("procedural library %s is damaged (%s): rebuilding it", d, ", ".join(damaged[:3]))
        shutil.rmtree(d, ignore_errors=True)
    with atomic_dir(d) as tmp:  # another process finishing first keeps its copy
        build_library(tmp, cfg.assets.procedural.per_category, cfg.assets.procedural.seed, progress=progress)
        man = index_models(tmp, "procedural", cfg.assets.freeze, cfg.assets.test_fraction, rules=cfg.assets.rules)
        man.write(tmp / "manifest.json", relative_root=True)  # root "." : the library can move with the cache
    return Manifest.read(man_path)


def partnet_dir(cfg: Config) -> Path:
    d = cfg.assets.partnet_dir or os.environ.get("DATAGEN_PARTNET_DIR")
    if not d:
        raise AssetError("assets.source is 'partnet' but neither assets.partnet_dir nor DATAGEN_PARTNET_DIR is set")
    return Path(os.path.abspath(Path(d).expanduser()))


def asset_roots(cfg: Config, man: Manifest | None = None) -> Roots:
    """The named roots (roots.py) of the configured asset, texture and HDR sources."""
    partnet = cfg.assets.partnet_dir
    if man is not None and man.source != "procedural":
        partnet = man.root
    return Roots.from_env(cache=cfg.resolved_cache_dir(), partnet=partnet, textures=cfg.materials.library,
                          hdri=cfg.lighting.hdr_dir)


def resolve_manifest(cfg: Config, progress: bool = True) -> Manifest:
    src = cfg.assets.source
    if src == "procedural":
        return ensure_procedural(cfg, progress)
    if src == "manifest":
        if not cfg.assets.manifest:
            raise AssetError("assets.source is 'manifest' but assets.manifest is not set")
        return Manifest.read(cfg.assets.manifest)
    root = partnet_dir(cfg)
    reference = Manifest.read(cfg.assets.reference) if cfg.assets.reference else None
    man = index_models(root, "partnet", cfg.assets.freeze, cfg.assets.test_fraction, progress=progress,
                       rules=cfg.assets.rules, reference=reference)
    return require_models(man)


def require_models(man: Manifest) -> Manifest:
    """A PartNet-Mobility index with a usable model, or one line why not: else every scene is
    skipped and a run "succeeds" with no frame, and an index of a folder one level off is empty."""
    if not man.models:
        why = (f"{len(man.skipped)} skipped, the first: {man.skipped[0]['reason']}" if man.skipped else
               "a model is a folder <id>/ with mobility.urdf and meta.json")
        raise AssetError(f"{man.root}: no usable PartNet-Mobility model ({why})")
    return man


@lru_cache(maxsize=64)
def _load(model_dir: str, model_id: str, source: str, freeze_json: str, rules_json: str, yaw_deg: float) -> ArticulatedModel:
    from ..config import AssetsConfig, FreezeConfig

    rules = AssetsConfig.model_validate({"rules": json.loads(rules_json)}).rules
    return load_model(model_dir, FreezeConfig.model_validate_json(freeze_json), model_id=model_id, source=source,
                      rules=rules, yaw_deg=yaw_deg)


def load_entry(man: Manifest, model_id: str, cfg: Config) -> ArticulatedModel:
    """Load (once per process) a manifest model with the configured freezing and category
    rules, turned by its yaw."""
    e = man.get(model_id)
    rules = json.dumps({k: v.model_dump() for k, v in cfg.assets.rules.items()}, sort_keys=True)
    m = _load(str(man.model_dir(e)), e.id, e.source, cfg.assets.freeze.model_dump_json(), rules, float(e.yaw_deg))
    if e.checksum and m.checksum != e.checksum:
        raise AssetError(f"{man.model_dir(e)}: content changed since it was indexed (checksum mismatch)")
    return m
