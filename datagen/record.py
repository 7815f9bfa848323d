"""dataset.json and the frame lists: what a dataset records about itself.

dataset.json is a function of the config, the asset source and the files on disk, plus a
``runs`` log of each invocation, so resumed, sharded and merged runs give the same dataset.
It is written when a run starts (``write_started``: the config is on disk before any scene),
and again at its end (``write_dataset_json``); ``check_same_config`` refuses to resume a
folder with another config, seed or shard (docs/FORMAT.md, "dataset.json").
"""
from __future__ import annotations

import json
import logging
from collections import Counter
from pathlib import Path

import numpy as np

from . import __version__
from .assets.library import asset_roots
from .assets.lighting import hdr_pool
from .assets.manifest import Manifest
from .config import Config
from .faults import checkpoint
from .fileio import JsonFileError, read_json, read_json_object, read_problem, write_json, write_text
from .layout import DATASET_FILE, SCENE_FILE, SPLITS, TRAIN_LIST, VAL_LIST, frames, iter_scenes, scenes
from .scene.sample import available_categories
from .seeding import seed_sequence

log = logging.getLogger("datagen")


# 2: OpenCV pixel centres (K's principal point ((W-1)/2, (H-1)/2)), depth channel Y, files
# as root references; datagen.io reads 1 and 2.
DATASET_FORMAT = "datagen-dataset/2"


def hdr_pools(cfg: Config, splits) -> dict[str, list]:
    """The HDR maps each split may use (generated into the cache on first use)."""
    return {s: hdr_pool(s, cfg.lighting.hdr_dir, cfg.lighting.pool[s], cfg.resolved_cache_dir(), cfg.lighting.resolution,
                        cfg.assets.test_fraction) for s in splits}


class ConfigMismatch(ValueError):
    """``--resume`` or ``merge`` with a config, seed or shard other than the dataset's own."""


def recorded_config(out: Path) -> dict | None:
    """The config a dataset folder was made with (dataset.json), or None where it has none;
    JsonFileError naming the file if it records one that does not load."""
    meta = read_dataset_json(Path(out))
    if "config" not in meta:
        return None
    from .config import as_recorded

    config_of(meta, Path(out) / DATASET_FILE)
    return as_recorded(meta["config"])


def config_of(meta: dict, f: Path) -> Config:
    """The config a dataset.json (``meta``, read from ``f``) records; JsonFileError naming the file
    and the field where it has none or it does not load."""
    from .config import ConfigError, as_recorded, load_config

    if "config" not in meta:
        raise JsonFileError(f, "field 'config' is missing")
    try:
        return load_config(data=as_recorded(meta["config"]))
    except ConfigError as e:
        raise JsonFileError(f, f"field 'config': {str(e).removeprefix('config error: ')}") from None


def recorded_shard(out: Path) -> tuple[int, int] | None:
    """The shard i/N a dataset folder holds (dataset.json), or None."""
    return shard_of(read_dataset_json(Path(out)))


def existing_scenes(out: Path) -> bool:
    return any(scenes(out, s) for s in SPLITS)


def check_same_config(cfg: Config, out: Path, shard: tuple[int, int] | None) -> None:
    """Refuse to resume ``out`` with another config, seed or shard than it was made with (runtime
    keys, config.RUNTIME_KEYS, may differ); one line naming the first difference."""
    from .config import first_difference, without_runtime_keys

    f = Path(out) / DATASET_FILE
    if not f.is_file():
        if existing_scenes(out):
            log.warning("%s has scenes but no dataset.json: its config cannot be checked; resuming with the one given",
                        out)
        return
    try:
        meta = read_json_object(f)
        recorded = without_runtime_keys(config_of(meta, f).portable_json())
    except JsonFileError as e:
        raise JsonFileError(f, f"{read_problem(e)}, so the config of its scenes cannot be checked; remove it to resume "
                               "with the config given, or choose a new --out") from None
    diff = first_difference(recorded, cfg.identity_json())
    if diff is None and tuple(meta.get("shard") or ()) != tuple(shard or ()):
        diff = ("--shard", _shard_text(meta.get("shard")), _shard_text(shard))
    if diff is not None:
        key, was, given = diff
        raise ConfigMismatch(f"{key}: {json.dumps(was)} in {out}, {json.dumps(given)} given; resume with the "
                             "dataset's own config (leave out --config to reuse it) or choose a new --out")


def _shard_text(shard) -> str:
    return f"{shard[0]}/{shard[1]}" if shard else "none"


def missing_categories(cfg: Config, man: Manifest, splits: list[str]) -> dict[str, list[str]]:
    """Per split, the configured categories the asset source has no model of (warned about)."""
    missing = {s: [c for c in cfg.assets.categories if c not in available_categories(cfg, man, s)] for s in splits}
    for s, cats in missing.items():
        if cats:
            log.warning("split %s: no %s models in the %s source; left out of sampling", s, ", ".join(cats), man.source)
    return missing


def code_version() -> str:
    """The generator's version, and its git commit where it runs from a checkout (``+g<sha>``,
    ``.dirty`` with uncommitted changes): each run in dataset.json says which code wrote it."""
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    if not (repo / ".git").exists():
        return __version__
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=repo, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo, capture_output=True,
                               text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__}+g{sha}{'.dirty' if dirty else ''}" if sha else __version__


def count_dataset(out: Path) -> dict:
    splits = {}
    for s in SPLITS:
        found = scenes(out, s)
        if found:
            splits[s] = {"scenes": len(found), "frames": sum(len(frames(sc)) for sc in found)}
    return splits


def _scene_logs(out: Path) -> tuple[dict, dict]:
    """Models skipped while sampling, and camera rejections, over every finished scene."""
    skipped, rejections = {}, Counter()
    for _, sc in iter_scenes(out):
        lg = read_json(sc / SCENE_FILE).get("log", {})
        skipped.update(lg.get("skipped_models", {}))
        rejections.update(lg.get("camera_rejections", {}))
    return skipped, dict(rejections)


def _shape_report(out: Path, roots) -> dict:
    """Assets on disk and their shape errors (asset.json)."""
    errors = []
    assets = sorted(d for d in (out / "assets").iterdir() if (d / "asset.json").exists()) if (out / "assets").is_dir() else []
    for d in assets:
        for p in read_json(d / "asset.json")["parts"]:
            if "shape_error" in p:
                errors.append({"asset": d.name, "part": p["index"], "error": roots.redact(p["shape_error"])})
    return {"assets": len(assets), "errors": errors}


def dataset_identity(cfg: Config, shard: tuple[int, int] | None = None, prev: dict | None = None) -> dict:
    """What says which run a dataset belongs to: its config (and hash), seed, shard and code. The
    config is the first run's (``prev``, with its runtime keys): the runs that resume it have the
    same ``identity_json`` and may differ only in keys that change no file."""
    return {"format": DATASET_FORMAT, "name": cfg.name, "generator": {"name": "datagen", "version": __version__},
            "seed": cfg.seed, "config": (prev or {}).get("config") or cfg.portable_json(),
            "config_hash": cfg.identity_hash(), "shard": list(shard) if shard else None}


def write_started(cfg: Config, out: Path, shard: tuple[int, int] | None, resume: bool) -> None:
    """dataset.json at the start of a run, before any scene: the config is on disk from the first
    moment, so a stopped or killed run is resumed (or refused) against it; ``complete`` false."""
    prev = read_dataset_json(out) if resume else {}
    data = {**{"splits": count_dataset(out), "runs": []}, **prev, **dataset_identity(cfg, shard, prev),
            "complete": False}
    write_json(out / DATASET_FILE, data)


def read_dataset_json(out: Path) -> dict:
    try:
        return read_json_object(out / DATASET_FILE) if (out / DATASET_FILE).exists() else {}
    except JsonFileError:
        return {}


def write_dataset_json(cfg: Config, out: Path, man: Manifest, pools: dict, *, failures: list, missing: dict,
                       run: dict | None = None, previous: list[dict] | None = None,
                       runs: list[dict] | None = None, complete: bool = True,
                       shard: tuple[int, int] | None = None, extra: dict | None = None) -> dict:
    """dataset.json: no absolute path in it (roots.py); error texts name files by root. All but
    ``runs`` (the previous file's plus ``run``, or ``runs`` as given) follows from the config, the
    asset source and the files on disk; ``complete``: every scene of the config (of ``shard``)
    is done or skipped, and the assets are exported."""
    roots = asset_roots(cfg, man).with_dataset(out)
    prev = read_dataset_json(out)
    old_fail = {(f["split"], f["scene"]): f for f in (previous if previous is not None else prev.get("skipped_scenes", []))}
    for f in failures:
        old_fail[(f["split"], f["scene"])] = {**f, "error": roots.redact(f["error"].splitlines()[0])}
    done = {(s, d.name) for s in SPLITS for d in scenes(out, s)}
    skipped = [f for k, f in sorted(old_fail.items()) if k not in done]
    skipped_models, rejections = _scene_logs(out)
    data = {
        **dataset_identity(cfg, shard, prev),
        "complete": complete,
        "assets": {"source": man.source, "root": roots.ref(man.root), "models": len(man.models),
                   "skipped_models": [{**m, "reason": roots.redact(m["reason"])} for m in man.skipped]
                   + [{"model": k, "reason": roots.redact(v)} for k, v in sorted(skipped_models.items())],
                   "missing_categories": missing},
        "lighting": {s: [{"id": e.id, "path": roots.ref(e.path), "kind": e.kind} for e in p]
                     for s, p in pools.items()},
        "splits": count_dataset(out),
        "skipped_scenes": skipped,
        "camera_rejections": dict(sorted(rejections.items())),
        "shapes": _shape_report(out, roots),
        **(extra or {}),
        "runs": runs if runs is not None else prev.get("runs", []) + ([run] if run else []),
    }
    write_frame_lists(cfg, out)
    checkpoint("dataset_json")
    write_json(out / DATASET_FILE, data)
    return data


def write_frame_lists(cfg: Config, out: Path) -> None:
    """train.txt and val.txt: the trainval frames split as the paper did (a seeded sample of
    ``splits.trainval.train_frames`` for training, the rest for validation). Drawn from all
    finished frames, so a resumed or merged run gives the lists of an uninterrupted one."""
    keys = [f"{s}/{sc.name}/{fr.name}" for s, sc in ((s, sc) for s in ("trainval",) for sc in scenes(out, s))
            for fr in frames(sc)]
    n = cfg.splits["trainval"].train_frames if "trainval" in cfg.splits else None
    if n is None or n >= len(keys):
        train = keys
    else:
        pick = np.random.default_rng(seed_sequence(cfg.seed, "train_list")).choice(len(keys), n, replace=False)
        train = [keys[k] for k in sorted(pick)]
    chosen = set(train)
    val = [k for k in keys if k not in chosen]  # keys.index in a sort was quadratic: hours at the paper's 188k
    write_text(out / TRAIN_LIST, "".join(k + "\n" for k in train))
    write_text(out / VAL_LIST, "".join(k + "\n" for k in val))


def shard_of(meta: dict) -> tuple[int, int] | None:
    """A shard folder's i/N: dataset.json's ``shard`` (older files: the one its runs name)."""
    if meta.get("shard"):
        return tuple(meta["shard"])
    named = {tuple(r["shard"]) for r in meta.get("runs", []) if r.get("shard")}
    return named.pop() if len(named) == 1 else None
