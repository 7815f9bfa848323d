"""``datagen generate``: scenes -> renders -> frames, then assets -> shapes, then dataset.json.

Work is split into scene jobs keyed by (split, scene index); a job's content depends on
nothing else, so any executor (executors.py), number of workers, order or shard split gives
the same dataset. Each scene is written to a temp folder and renamed into place when
complete; ``resume`` skips finished scenes and removes what a killed run left behind. One
run at a time holds an output folder (a lock a killed run releases with its death).
dataset.json is a function of the config, the asset source and the files on disk, plus a
``runs`` log of each invocation, so resumed, sharded and merged runs give the same dataset.
"""
from __future__ import annotations

import fcntl
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .assets.library import asset_roots, resolve_manifest
from .assets.lighting import hdr_pool
from .assets.manifest import Manifest
from .config import Config
from .executors import make_executor
from .job import SceneCheck, SceneResult, SceneWorker, StageSeconds, WorkerSetup
from .faults import checkpoint, mark_driver
from .fileio import TMP_MARK, clean_dead_tmp, read_json, write_json, write_text
from .stopping import kill_holders, stop_on_signals
from .layout import (DATASET_FILE, FRAME_FILES, SCENE_FILE, SPLITS, TRAIN_LIST, VAL_LIST, clean_stale_tmp, frames,
                     iter_scenes, scene_dir, scenes)
from .scene.sample import SceneFailed, available_categories
from .seeding import seed_sequence

log = logging.getLogger("datagen")


# 2: OpenCV pixel centres (K's principal point ((W-1)/2, (H-1)/2)), depth channel Y, files
# as root references; datagen.io reads 1 and 2.
DATASET_FORMAT = "datagen-dataset/2"
LOCK_FILE = ".datagen.lock"


class OutputExists(RuntimeError):
    pass


class OutputLocked(RuntimeError):
    """Another run is writing the output folder."""


class OutputLock:
    """An exclusive lock on an output folder (``flock``: released by the kernel when the
    holder dies, so a killed run never leaves a stale lock; the file is removed on release)."""

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK_FILE
        self.fd = None

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode().strip() or "?"
            os.close(fd)
            raise OutputLocked(f"{self.path.parent} is being written by another datagen run (pid {holder}); "
                               "wait for it to end or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            self.path.unlink(missing_ok=True)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


def scene_complete(folder: Path) -> bool:
    """A scene folder counts as done when its scene.json lists frames whose files all exist."""
    f = folder / SCENE_FILE
    if not f.exists():
        return False
    try:
        spec = read_json(f)
    except json.JSONDecodeError:
        return False
    return all((folder / c["id"] / name).exists() for c in spec["cameras"] for name in FRAME_FILES)


def hdr_pools(cfg: Config, splits) -> dict[str, list]:
    """The HDR maps each split may use (generated into the cache on first use)."""
    return {s: hdr_pool(s, cfg.lighting.hdr_dir, cfg.lighting.pool[s], cfg.resolved_cache_dir(), cfg.lighting.resolution,
                        cfg.assets.test_fraction) for s in splits}


def generate_scene(cfg: Config, split: str, index: int, out: Path) -> Path:
    """Sample, render and write one scene of the config into ``out`` (no shapes, no
    dataset.json); returns its folder. For looking at one scene (``debug-scene``)."""
    man = resolve_manifest(cfg, progress=False)
    worker = SceneWorker(WorkerSetup(cfg, man, hdr_pools(cfg, [split]), Path(out)))
    try:
        res = worker.run(split, index)
    finally:
        worker.close()
    if res.error:
        raise SceneFailed(f"{split} scene {index}: {res.error}")
    return scene_dir(out, split, index)


def plan_jobs(cfg: Config, out: Path, splits: list[str], resume: bool, shard: tuple[int, int] | None = None):
    """The scene jobs still to do; with ``shard`` (i, N) only every N-th, from the i-th (0-based),
    of the run's jobs counted over the splits in order: N shards are disjoint and cover all."""
    jobs, done = [], 0
    k = -1
    for split in splits:
        for i in range(cfg.splits[split].scenes):
            k += 1
            if shard is not None and k % shard[1] != shard[0]:
                continue
            if resume and scene_complete(scene_dir(out, split, i)):
                done += 1
                continue
            jobs.append((split, i))
    return jobs, done


def existing_scenes(out: Path) -> bool:
    return any(scenes(out, s) for s in SPLITS)


def clean_leftovers(out: Path) -> int:
    """Remove what killed runs leave: hidden scene folders, render folders and partial files."""
    n = sum(clean_stale_tmp(out / s) for s in SPLITS)
    for d in out.glob(".tmp-render-*"):
        shutil.rmtree(d, ignore_errors=True)
        n += 1
    for f in list(out.glob(f".*{TMP_MARK}*")) + list((out / "assets").glob(f"*/.*{TMP_MARK}*")) + \
            list((out / "assets").glob(f"*/parts/*/.*{TMP_MARK}*")):
        shutil.rmtree(f, ignore_errors=True) if f.is_dir() else f.unlink(missing_ok=True)
        n += 1
    return n


class ConfigMismatch(ValueError):
    """``--resume`` or ``merge`` with a config, seed or shard other than the dataset's own."""


def recorded_config(out: Path) -> dict | None:
    """The config a dataset folder was made with (dataset.json), or None where it has none."""
    return _read_dataset_json(Path(out)).get("config")


def recorded_shard(out: Path) -> tuple[int, int] | None:
    """The shard i/N a dataset folder holds (dataset.json), or None."""
    return _shard_of(_read_dataset_json(Path(out)))


def check_same_config(cfg: Config, out: Path, shard: tuple[int, int] | None) -> None:
    """Refuse to resume ``out`` with another config, seed or shard than it was made with (runtime
    keys, config.RUNTIME_KEYS, may differ); one line naming the first difference."""
    from .config import first_difference, load_config, without_runtime_keys

    f = Path(out) / DATASET_FILE
    if not f.is_file():
        if existing_scenes(out):
            log.warning("%s has scenes but no dataset.json: its config cannot be checked; resuming with the one given",
                        out)
        return
    meta = read_json(f)
    recorded = without_runtime_keys(load_config(data=meta["config"]).portable_json())
    diff = first_difference(recorded, cfg.identity_json())
    if diff is None and tuple(meta.get("shard") or ()) != tuple(shard or ()):
        diff = ("--shard", _shard_text(meta.get("shard")), _shard_text(shard))
    if diff is not None:
        key, was, given = diff
        raise ConfigMismatch(f"{key}: {json.dumps(was)} in {out}, {json.dumps(given)} given; resume with the "
                             "dataset's own config (leave out --config to reuse it) or choose a new --out")


def _shard_text(shard) -> str:
    return f"{shard[0]}/{shard[1]}" if shard else "none"


@dataclass(frozen=True)
class RunOptions:
    """How one ``generate`` runs. Only ``splits`` and ``shard`` choose what it writes (which
    scenes); the rest never changes a file."""

    splits: tuple[str, ...] | None = None  # default: every split of the config
    resume: bool = False
    progress: bool = True
    shapes: bool = True
    check: bool = False  # validate --deep each scene as it is finished (check.json)
    executor: str = "local"  # or "ray"
    address: str | None = None  # a Ray cluster to join
    shard: tuple[int, int] | None = None  # (i, N) for batch schedulers (merge after)
    verbose: bool = True
    workers: int | None = None  # default: the config's


@dataclass
class RunSummary:
    """One ``generate`` invocation: the ``runs`` entry of dataset.json."""

    code: str
    executor: str
    workers: int
    shard: list[int] | None
    workers_used: int
    scenes: int
    frames: int
    resumed_scenes: int
    failed_scenes: int
    wall_seconds: float
    frames_per_second: float
    camera_rejections: dict[str, int]
    seconds: dict[str, float]  # StageSeconds summed, plus scenes_wall and shapes

    @classmethod
    def of(cls, results: list[SceneResult], opts: RunOptions, *, workers: int, resumed: int, wall: float,
           scenes_wall: float, shapes: float) -> "RunSummary":
        seconds = {k: sum(getattr(r.seconds, k) for r in results) for k in StageSeconds.__dataclass_fields__}
        seconds.update(scenes_wall=scenes_wall, shapes=shapes)
        rejections = Counter()
        for r in results:
            rejections.update(r.camera_rejections)
        frames_done = sum(r.frames for r in results)
        return cls(code_version(), opts.executor, workers, list(opts.shard) if opts.shard else None,
                   len({r.worker for r in results if r.worker}), len(results), frames_done, resumed,
                   sum(1 for r in results if r.error), wall, frames_done / wall if wall > 0 else 0.0,
                   dict(rejections), seconds)

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class CheckSummary:
    """``generate --check``: the deep validation of the scenes this run wrote."""

    scenes: int
    frames: int
    failed_frames: int
    errors: list[str]

    @classmethod
    def of(cls, checks: list[SceneCheck]) -> "CheckSummary":
        return cls(len(checks), sum(len(c.frames) for c in checks), sum(c.failed_frames for c in checks),
                   [e for c in checks for e in c.errors])


@dataclass
class GenerateResult:
    """What ``generate`` did: dataset.json as written, this run, and its checks."""

    dataset: dict
    run: RunSummary
    check: CheckSummary | None = None


def generate(cfg: Config, out: str | Path, opts: RunOptions = RunOptions()) -> GenerateResult:
    """Generate the configured scenes into ``out``. A stop signal raises ``stopping.Stopped`` once
    the workers are stopped and ``out`` is resumable."""
    out = Path(out)
    splits = list(opts.splits or [s for s in SPLITS if s in cfg.splits])
    for s in splits:
        if s not in cfg.splits:
            raise ValueError(f"split {s!r} is not in the config's splits {sorted(cfg.splits)}")
    if opts.resume:
        check_same_config(cfg, out, opts.shard)
    elif existing_scenes(out):
        raise OutputExists(f"{out} already holds scenes; pass --resume to continue it or choose a new --out")
    out.mkdir(parents=True, exist_ok=True)
    mark_driver()
    with stop_on_signals(), OutputLock(out):
        n, dead = clean_leftovers(out), clean_dead_tmp(stop=kill_holders)
        if n:
            log.info("removed %d unfinished files and folders from an interrupted run in %s", n, out)
        if dead:
            log.info("removed %d temp folders of processes that are gone from %s", dead, tempfile.gettempdir())
        write_started(cfg, out, opts.shard, opts.resume)
        try:
            return _generate(cfg, out, splits, opts)
        finally:  # a run stopped by an error (a full disk) or a signal leaves no half-written scene either
            clean_leftovers(out)
            clean_dead_tmp(stop=kill_holders)  # the temp folders of pool workers, which end without atexit


def _generate(cfg: Config, out: Path, splits: list[str], opts: RunOptions) -> GenerateResult:
    t_start = time.perf_counter()
    workers = opts.workers or cfg.workers
    man = resolve_manifest(cfg, progress=opts.progress)
    pools = hdr_pools(cfg, splits)
    missing = missing_categories(cfg, man, splits)
    jobs, done = plan_jobs(cfg, out, splits, opts.resume, opts.shard)
    ex = make_executor(opts.executor, WorkerSetup(cfg, man, pools, out, opts.check, opts.verbose), workers,
                       opts.address)
    finished = False
    try:
        results, t_scenes = _run_scenes(ex, jobs, opts.progress)
        failures = [{"split": r.split, "scene": f"{r.index:06d}", "error": r.error} for r in results if r.error]
        for f in failures:
            log.warning("scene %s/%s skipped: %s", f["split"], f["scene"], f["error"].splitlines()[0])
            log.debug("%s", f["error"])
        t_shapes = time.perf_counter()
        if opts.shapes:
            from .shape.export import export_assets

            export_assets(cfg, man, out, progress=opts.progress, executor=ex)
        t_shapes = time.perf_counter() - t_shapes
        finished = True
    finally:
        ex.close(graceful=finished)  # stopped or failed: the workers are terminated, not waited for
    run = RunSummary.of(results, opts, workers=workers, resumed=done, wall=time.perf_counter() - t_start,
                        scenes_wall=t_scenes, shapes=t_shapes)
    left, _ = plan_jobs(cfg, out, [s for s in SPLITS if s in cfg.splits], True, opts.shard)
    failed = {(f["split"], int(f["scene"])) for f in failures}
    data = write_dataset_json(cfg, out, man, pools, failures=failures, missing=missing, run=run.to_json(),
                              complete=opts.shapes and all(j in failed for j in left), shard=opts.shard)
    checks = [r.check for r in results if r.check is not None]
    return GenerateResult(data, run, CheckSummary.of(checks) if opts.check else None)


def missing_categories(cfg: Config, man: Manifest, splits: list[str]) -> dict[str, list[str]]:
    """Per split, the configured categories the asset source has no model of (warned about)."""
    missing = {s: [c for c in cfg.assets.categories if c not in available_categories(cfg, man, s)] for s in splits}
    for s, cats in missing.items():
        if cats:
            log.warning("split %s: no %s models in the %s source; left out of sampling", s, ", ".join(cats), man.source)
    return missing


def _run_scenes(ex, jobs: list, progress: bool) -> tuple[list[SceneResult], float]:
    """Every job through the executor, with a progress bar; the results and the seconds taken."""
    results: list[SceneResult] = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="scenes", unit="scene", file=sys.stderr)
    try:
        for r in ex.run(jobs):
            results.append(r)
            if bar:
                frames_done = sum(x.frames for x in results)
                bar.set_postfix(frames=frames_done, fps=f"{frames_done / max(time.perf_counter() - t0, 1e-9):.2f}",
                                refresh=False)
                bar.update(1)
    finally:
        if bar:
            bar.close()  # before a stop's own line
    return results, time.perf_counter() - t0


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
    prev = _read_dataset_json(out) if resume else {}
    data = {**{"splits": count_dataset(out), "runs": []}, **prev, **dataset_identity(cfg, shard, prev),
            "complete": False}
    write_json(out / DATASET_FILE, data)


def _read_dataset_json(out: Path) -> dict:
    try:
        return read_json(out / DATASET_FILE) if (out / DATASET_FILE).exists() else {}
    except json.JSONDecodeError:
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
    prev = _read_dataset_json(out)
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


def merge(out: str | Path, shard_dirs: list[str | Path], cfg: Config | None = None, partial: bool = False) -> dict:
    """Copy the scenes and assets of shard outputs into ``out`` (hard links on one filesystem) and
    write its dataset.json as one run would have (``runs`` gathers the shards'). The shards must be
    one run's: one config, each i/N exactly once and finished (``partial``: what is there, the
    missing and unfinished shards recorded in dataset.json)."""
    from .config import load_config

    out = Path(out)
    shard_dirs = [Path(d) for d in shard_dirs]
    metas = []
    for d in shard_dirs:
        if not (d / DATASET_FILE).is_file():
            raise FileNotFoundError(f"{d}: not a dataset folder (dataset.json is missing)")
        metas.append(read_json(d / DATASET_FILE))
    _same_configs(shard_dirs, metas)
    shards = check_shard_set(shard_dirs, metas, partial)
    cfg = cfg or load_config(data=metas[0]["config"])
    out.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):
        for d in shard_dirs:
            for split, sc in iter_scenes(d):
                dst = out / split / sc.name
                if not dst.exists():
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copytree(sc, dst, copy_function=os.link if _same_fs(sc, out) else shutil.copy2)
            for a in (d / "assets").iterdir() if (d / "assets").is_dir() else []:
                if not (out / "assets" / a.name).exists():
                    shutil.copytree(a, out / "assets" / a.name)
        man = resolve_manifest(cfg, progress=False)
        splits = [s for s in SPLITS if s in cfg.splits]
        failures = [f for m in metas for f in m.get("skipped_scenes", [])]
        whole = not shards["missing"] and not shards["unfinished"]
        data = write_dataset_json(cfg, out, man, hdr_pools(cfg, splits), failures=[],
                                  missing=missing_categories(cfg, man, splits), previous=failures,
                                  runs=[r for m in metas for r in m.get("runs", [])], complete=whole,
                                  extra=None if whole else {"partial_merge": shards})
    return data


def _same_configs(dirs: list[Path], metas: list[dict]) -> None:
    from .config import first_difference, load_config

    ids = [load_config(data=m["config"]).identity_json() for m in metas]
    for d, ident in zip(dirs[1:], ids[1:]):
        diff = first_difference(ids[0], ident)
        if diff is not None:
            key, a, b = diff
            raise ConfigMismatch(f"the shards were made with different configs ({key}: {json.dumps(a)} in {dirs[0]}, "
                                 f"{json.dumps(b)} in {d}); merge only shards of one run")


def _shard_of(meta: dict) -> tuple[int, int] | None:
    """A shard folder's i/N: dataset.json's ``shard`` (older files: the one its runs name)."""
    if meta.get("shard"):
        return tuple(meta["shard"])
    named = {tuple(r["shard"]) for r in meta.get("runs", []) if r.get("shard")}
    return named.pop() if len(named) == 1 else None


def check_shard_set(dirs: list[Path], metas: list[dict], partial: bool) -> dict:
    """Each i/N exactly once, all of one N, each finished; else one line naming the shards
    (``partial`` lets missing and unfinished ones pass). Returns N, the shards merged, the
    missing ones and the unfinished folders."""
    given: dict[tuple[int, int], list[Path]] = {}
    for d, m in zip(dirs, metas):
        sh = _shard_of(m)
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
    unfinished = [(d, _shard_of(m)[0]) for d, m in zip(dirs, metas) if m.get("complete") is False]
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
