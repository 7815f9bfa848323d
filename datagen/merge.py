"""``datagen merge``: shard outputs (``generate --shard i/N``) into one dataset, as one run would give.

The shards must be one run's: one config, each i/N exactly once, each finished
(``partial`` merges what is there and records the rest in dataset.json).
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from .assets.library import resolve_manifest
from .config import Config
from .fileio import OutputLock, read_json_object
from .layout import DATASET_FILE, SPLITS, clean_stale_tmp, is_dataset, iter_scenes, scene_tmp_dir
from .record import ConfigMismatch, config_of, hdr_pools, missing_categories, shard_of, write_dataset_json


def merge(out: str | Path, shard_dirs: list[str | Path], cfg: Config | None = None, partial: bool = False) -> dict:
    """Copy the scenes and assets of shard outputs into ``out`` (hard links on one filesystem) and
    write its dataset.json as one run would have (``runs`` gathers the shards'). The shards must be
    one run's: one config, each i/N exactly once and finished (``partial``: what is there, the
    missing and unfinished shards recorded in dataset.json)."""
    out = Path(out)
    shard_dirs = [Path(d) for d in shard_dirs]
    metas, configs = [], []
    for d in shard_dirs:
        if not is_dataset(d):
            raise FileNotFoundError(f"{d}: not a dataset folder (dataset.json is missing)")
        metas.append(read_json_object(d / DATASET_FILE))
        configs.append(config_of(metas[-1], d / DATASET_FILE))
    _same_configs(shard_dirs, configs)
    shards = check_shard_set(shard_dirs, metas, partial)
    _check_out(out, shard_dirs, configs[0])
    cfg = cfg or configs[0]
    out.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):
        for folder in [*SPLITS, "assets"]:  # what an interrupted merge left half-copied
            clean_stale_tmp(out / folder)
        for d in shard_dirs:
            for split, sc in iter_scenes(d):
                _copy_whole(sc, out / split / sc.name, link=_same_fs(sc, out))
            for a in (d / "assets").iterdir() if (d / "assets").is_dir() else []:
                _copy_whole(a, out / "assets" / a.name, link=False)
        man = resolve_manifest(cfg, progress=False)
        splits = [s for s in SPLITS if s in cfg.splits]
        failures = [f for m in metas for f in m.get("skipped_scenes", [])]
        whole = not shards["missing"] and not shards["unfinished"]
        data = write_dataset_json(cfg, out, man, hdr_pools(cfg, splits), failures=[],
                                  missing=missing_categories(cfg, man, splits), previous=failures,
                                  runs=[r for m in metas for r in m.get("runs", [])], complete=whole,
                                  extra=None if whole else {"partial_merge": shards})
    return data


def _check_out(out: Path, shard_dirs: list[Path], cfg: Config) -> None:
    """Merging into a shard would overwrite its record (it would be a shard no more), and into
    another run's dataset would keep that run's scenes under this run's record; a folder with an
    earlier merge of this run (a partial one, or one interrupted) goes on."""
    from .config import first_difference

    if any(out.resolve() == d.resolve() for d in shard_dirs):
        raise ConfigMismatch(f"{out}: one of the shards; merge into a folder of its own")
    if not is_dataset(out):
        return
    meta = read_json_object(out / DATASET_FILE)
    if meta.get("shard"):  # generate --shard's record (a merge's names none)
        raise ConfigMismatch(f"{out}: a shard's folder ({'/'.join(map(str, meta['shard']))}); merge into a folder "
                             "of its own")
    diff = first_difference(cfg.identity_json(), config_of(meta, out / DATASET_FILE).identity_json())
    if diff is not None:
        raise ConfigMismatch(f"{out}: holds a dataset of another config ({diff[0]}); merge into a folder of its own")


def _copy_whole(src: Path, dst: Path, link: bool) -> None:
    """Copy a scene's or an asset's folder under a temporary name and rename it when whole, so that
    an interrupted merge leaves no half folder that the next one would take as copied."""
    if dst.exists():
        return
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = scene_tmp_dir(dst.parent, dst.name)
    shutil.copytree(src, tmp, copy_function=os.link if link else shutil.copy2)
    tmp.rename(dst)


def _same_configs(dirs: list[Path], configs: list[Config]) -> None:
    from .config import first_difference

    ids = [c.identity_json() for c in configs]
    for d, ident in zip(dirs[1:], ids[1:]):
        diff = first_difference(ids[0], ident)
        if diff is not None:
            key, a, b = diff
            raise ConfigMismatch(f"the shards were made with different configs ({key}: {json.dumps(a)} in {dirs[0]}, "
                                 f"{json.dumps(b)} in {d}); merge only shards of one run")


def check_shard_set(dirs: list[Path], metas: list[dict], partial: bool) -> dict:
    """Each i/N exactly once, all of one N, each finished; else one line naming the shards
    (``partial`` lets missing and unfinished ones pass). Returns N, the shards merged, the
    missing ones and the unfinished folders."""
    given: dict[tuple[int, int], list[Path]] = {}
    for d, m in zip(dirs, metas):
        sh = shard_of(m)
        if sh is None:
            raise ConfigMismatch(f"{d}: not a shard (made without --shard i/N); merge takes generate --shard outputs")
        given.setdefault(sh, []).append(d)
    ns = sorted({n for _, n in given})
    if len(ns) > 1:
        raise ConfigMismatch("shards of different N: " + ", ".join(f"{i}/{n} ({', '.join(map(str, ds))})"
                                                                   for (i, n), ds in sorted(given.items())))
    n = ns[0]
    for (i, _), ds in sorted(given.items()):
        if len(ds) > 1:
            raise ConfigMismatch(f"shard {i}/{n} given {len(ds)} times ({', '.join(map(str, ds))}); each shard once")
    missing = [i for i in range(n) if (i, n) not in given]
    unfinished = [(d, shard_of(m)[0]) for d, m in zip(dirs, metas) if m.get("complete") is False]
    if missing and not partial:
        raise ConfigMismatch(f"shard{'s' if len(missing) > 1 else ''} {', '.join(f'{i}/{n}' for i in missing)} "
                             f"missing (given: {', '.join(f'{i}/{n}' for i, _ in sorted(given))}); "
                             "pass --partial to merge what is there")
    if unfinished and not partial:
        d, i = unfinished[0]
        raise ConfigMismatch(f"{d}: shard {i}/{n} did not finish; resume it (datagen generate --out {d} --resume) "
                             "or pass --partial")
    return {"shards": n, "merged": sorted(i for i, _ in given), "missing": missing,
            "unfinished": sorted(i for _, i in unfinished)}


def _same_fs(a: Path, b: Path) -> bool:
    try:
        return os.stat(a).st_dev == os.stat(b).st_dev
    except OSError:
        return False
