"""``datagen generate``: scenes -> renders -> frames, then assets -> shapes, then dataset.json.

Work is split into scene jobs keyed by (split, scene index); a job's content depends on
nothing else, so any executor (executors.py), number of workers, order or shard split gives
the same dataset. Each scene is written to a temp folder and renamed into place when
complete; ``resume`` skips finished scenes and removes what a killed run left behind. One
run at a time holds an output folder (a lock a killed run releases with its death).
dataset.json is record.py's; merging shards, merge.py's.
"""
from __future__ import annotations

import logging
import shutil
import sys
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from .assets.library import resolve_manifest
from .config import Config
from .executors import make_executor
from .faults import mark_driver
from .fileio import TMP_MARK, JsonFileError, OutputLock, clean_dead_tmp, read_json_object
from .job import SceneCheck, SceneResult, SceneWorker, StageSeconds, WorkerSetup
from .layout import FRAME_FILES, SCENE_FILE, SPLITS, clean_stale_tmp, is_dataset, scene_dir, scene_frame_names
from .record import (check_same_config, code_version, existing_scenes, hdr_pools, missing_categories,
                     write_dataset_json, write_started)
from .scene.sample import SceneFailed
from .sensor.stereo import cv2_module
from .stopping import end_holders, stop_on_signals

log = logging.getLogger("datagen")

class OutputExists(RuntimeError):
    pass


def scene_complete(folder: Path) -> bool:
    """A scene folder counts as done when its scene.json lists frames whose files all exist (a
    scene.json that cannot be read is a scene to make again)."""
    f = folder / SCENE_FILE
    if not f.exists():
        return False
    try:
        names = scene_frame_names(read_json_object(f))
    except (JsonFileError, KeyError, TypeError):
        return False
    return all((folder / n / name).exists() for n in names for name in FRAME_FILES)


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


def remove_damaged_scenes(out: Path, jobs: list[tuple[str, int]]) -> None:
    """Scene folders a resumed run is to make again are incomplete (a frame file deleted, a
    scene.json damaged: a run never leaves one, scenes appear whole). They go before the new
    copy is written, which would otherwise yield to the folder already there."""
    for split, i in jobs:
        d = scene_dir(out, split, i)
        if d.exists():
            log.warning("%s/%s is incomplete or damaged: made again", split, d.name)
            shutil.rmtree(d)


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
    if cfg.sensor.on:
        cv2_module()  # one line before anything is written where the sensor's matcher is missing
    splits = list(opts.splits or [s for s in SPLITS if s in cfg.splits])
    for s in splits:
        if s not in cfg.splits:
            raise ValueError(f"split {s!r} is not in the config's splits {sorted(cfg.splits)}")
    if opts.resume:
        check_same_config(cfg, out, opts.shard)
    elif existing_scenes(out):
        raise OutputExists(f"{out} already holds scenes; pass --resume to continue it or choose a new --out")
    else:
        refuse_foreign_files(out)
    out.mkdir(parents=True, exist_ok=True)
    mark_driver()
    with stop_on_signals(), OutputLock(out):
        n, dead = clean_leftovers(out), clean_dead_tmp(stop=end_holders)
        if n:
            log.info("removed %d unfinished files and folders from an interrupted run in %s", n, out)
        if dead:
            log.info("removed %d temp folders of processes that are gone from %s", dead, tempfile.gettempdir())
        write_started(cfg, out, opts.shard, opts.resume)
        try:
            return _generate(cfg, out, splits, opts)
        finally:  # a run stopped by an error (a full disk) or a signal leaves no half-written scene either
            clean_leftovers(out)
            clean_dead_tmp(stop=end_holders)  # the temp folders of pool workers, which end without atexit


def refuse_foreign_files(out: Path) -> None:
    """A new dataset goes into an empty or new folder (or an earlier dataset's, which has its
    dataset.json): files of something else beside it would mix with the frames."""
    if not out.is_dir() or is_dataset(out):
        return
    other = sorted(p.name for p in out.iterdir())
    if other:
        raise OutputExists(f"{out} is not a dataset and holds other files ({', '.join(other[:3])}"
                           f"{', ...' if len(other) > 3 else ''}); choose an empty or new --out")


def _generate(cfg: Config, out: Path, splits: list[str], opts: RunOptions) -> GenerateResult:
    t_start = time.perf_counter()
    workers = opts.workers or cfg.workers
    man = resolve_manifest(cfg, progress=opts.progress)
    pools = hdr_pools(cfg, splits)
    missing = missing_categories(cfg, man, splits)
    jobs, done = plan_jobs(cfg, out, splits, opts.resume, opts.shard)
    remove_damaged_scenes(out, jobs)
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
