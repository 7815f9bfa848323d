"""Where scene jobs run: in this process, a local process pool, or a Ray cluster.

A job is (split, scene index); its result (``SceneResult``) depends on nothing else, so the
executor and its worker count never change a dataset. Every executor keeps one
``SceneWorker`` -- manifest, HDR pools, one Blender session -- per worker process for many
scenes. Blender's own output (render progress, "Saved: ...", OBJ import timings) goes to
``<out>/logs/worker-<pid>.log`` unless ``verbose``.

- ``local``: ``workers`` processes (spawned; one runs in this process).
- ``ray``: one Ray actor per worker (``--address auto`` or ``HOST:PORT`` joins a cluster,
  none starts a local one with a worker per core). A worker that dies (SIGKILL, OOM) is
  restarted and its scene retried; the dead one's half-written scene folder is hidden
  (``.tmp-``) and removed at the end of the run.
"""
from __future__ import annotations

import errno
import json
import logging
import multiprocessing as mp
import os
import sys
import tempfile
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

from .assets.library import asset_roots
from .assets.manifest import Manifest
from .assets.model import AssetError
from .config import Config
from .export.writer import finish_scene, write_frame
from .faults import checkpoint
from .fileio import private_tmpdir, write_json
from .layout import CHECK_FILE, SCENE_FILE, scene_tmp_dir
from .roots import Roots
from .scene.sample import SceneFailed, sample_scene
from .scene.spec import SceneSpec
from .stopping import as_worker, reclaim_signals, release, watch_folder

log = logging.getLogger("datagen")
LOG_DIR = "logs"


class DiskFull(OSError):
    """No space left on the device: the run stops (finished scenes are kept)."""

    @classmethod
    def of(cls, e: OSError) -> "DiskFull":
        return cls(errno.ENOSPC, os.strerror(errno.ENOSPC), e.filename)


@dataclass
class SceneResult:
    split: str
    index: int
    frames: int = 0
    error: str = ""
    timings: dict = field(default_factory=dict)
    cameras_sampled: int = 0
    skipped_models: dict = field(default_factory=dict)
    check: dict | None = None
    worker: int = 0  # pid


def check_written_scene(tmp: Path, final: Path, hfov_deg: float, roots: Roots) -> dict:
    """``validate --deep`` of a scene before it is moved into place; the result goes to check.json."""
    from .validate.checks import Report, check_scene

    rep = Report()
    check_scene(tmp, rep, None, True, hfov_deg, roots)
    d = rep.deep
    result = {"ok": rep.ok, "errors": [e.replace(str(tmp), str(final.name)) for e in rep.errors],
              "frames": {k.rsplit("/", 1)[1]: {"depth_median_mm": a, "part_agreement": b}
                         for k, a, b in zip(d["frame_keys"], d["depth_median_mm"], d["part_agreement"])}}
    failed = {e.split(":", 1)[0].rsplit("/", 1)[-1] for e in result["errors"]}
    for fid, f in result["frames"].items():
        f["ok"] = fid not in failed
    write_json(tmp / CHECK_FILE, result)
    return result


@contextmanager
def native_output(path: Path | None):
    """Send everything written to file descriptors 1 and 2 (C libraries: Blender) to ``path``."""
    if path is None:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with open(path, "ab") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)


class SceneWorker:
    """One worker's state: the manifest, HDR pools and one Blender session, for many scenes."""

    def __init__(self, cfg: Config, man: Manifest, pools: dict, out: Path, check: bool = False, verbose: bool = True):
        self.cfg, self.man, self.pools, self.out, self.check = cfg, man, pools, Path(out), check
        self.roots = asset_roots(cfg, man).with_dataset(out)
        self.log_file = None if verbose else self.out / LOG_DIR / f"worker-{os.getpid()}.log"
        self.session = None

    def run(self, split: str, index: int) -> SceneResult:
        res = SceneResult(split, index, worker=os.getpid())
        t0 = time.perf_counter()
        try:
            spec = sample_scene(self.cfg, self.man, split, index, self.pools[split], res.timings)
        except (SceneFailed, AssetError) as e:
            res.error = str(e)
            return res
        res.timings["scene"] = time.perf_counter() - t0
        res.cameras_sampled = spec.log["cameras_sampled"]
        res.skipped_models = spec.log["skipped_models"]
        res.timings["camera_rejections"] = spec.log["camera_rejections"]
        self.render_scene(spec, res)
        return res

    def render_scene(self, spec: SceneSpec, res: SceneResult) -> None:
        from .render.blender import BlenderSession

        if self.session is None:
            with native_output(self.log_file):
                self.session = BlenderSession(self.cfg.render.device, self.cfg.render.threads, self.out)
        split_dir = self.out / spec.split
        split_dir.mkdir(parents=True, exist_ok=True)
        tmp = scene_tmp_dir(split_dir, spec.scene_id)
        tmp.mkdir(parents=True, exist_ok=True)
        spec.log["device"] = None
        with native_output(self.log_file):
            self.session.build(spec)
        spec.log["device"] = self.session.device
        res.timings["build"] = self.session.build_seconds
        res.timings["render"] = 0.0
        res.timings["export"] = 0.0
        for cam in spec.cameras:
            with native_output(self.log_file):
                fr = self.session.render(cam)
            res.timings["render"] += fr.render_seconds
            t = time.perf_counter()
            write_frame(tmp / cam.id, spec, cam, fr.rgb, fr.depth, fr.part, self.cfg.render.depth_mm_png)
            res.timings["export"] += time.perf_counter() - t
            res.frames += 1
        spec.write(tmp / SCENE_FILE, self.roots)
        if self.check:
            t = time.perf_counter()
            res.check = check_written_scene(tmp, split_dir / spec.scene_id, self.cfg.camera.hfov_deg, self.roots)
            res.timings["check"] = time.perf_counter() - t
        finish_scene(tmp, split_dir / spec.scene_id)
        checkpoint("scene_done")

    def safe_run(self, split: str, index: int) -> SceneResult:
        """``run``, with a crash in one scene turned into its error (a full disk stops all)."""
        try:
            return self.run(split, index)
        except Exception as e:  # a crash in one scene must not take the run down
            if isinstance(e, OSError) and e.errno == errno.ENOSPC:
                raise DiskFull.of(e) from None
            return SceneResult(split, index, error=f"{e.__class__.__name__}: {e}\n{traceback.format_exc(limit=4)}")

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None


_WORKER: SceneWorker | None = None


def _init_pool_worker(cfg_json: str, man_json: str, pools: dict, out: str, check: bool, verbose: bool) -> None:
    global _WORKER
    from .native import drop_inherited_blender_paths

    as_worker()
    drop_inherited_blender_paths()
    logging.getLogger("bpy").setLevel(logging.WARNING)
    import atexit

    _WORKER = SceneWorker(Config.model_validate_json(cfg_json), Manifest.from_json(json.loads(man_json)), pools,
                          Path(out), check, verbose)
    atexit.register(_WORKER.close)


def _pool_job(job) -> SceneResult:
    return _WORKER.safe_run(*job)


def _worker_args(cfg, man, pools, out, check, verbose):
    return cfg.model_dump_json(), json.dumps(man.to_json()), pools, str(out), check, verbose


class LocalExecutor:
    """Scenes in this process (one worker) or in a pool of spawned processes that die with it."""

    name = "local"

    def __init__(self, cfg: Config, man: Manifest, pools: dict, out: Path, check: bool, verbose: bool, workers: int):
        self.args = (cfg, man, pools, out, check, verbose)
        self.workers = workers
        self.pool = None
        self.worker = None

    def run(self, jobs: list) -> Iterator[SceneResult]:
        if self.workers <= 1 or len(jobs) <= 1:
            self.worker = SceneWorker(*self.args)
            for job in jobs:
                yield self.worker.safe_run(*job)
            self.worker.close()
            self.worker = None
            return
        ctx = mp.get_context("spawn")
        self.pool = ctx.Pool(min(self.workers, len(jobs)), initializer=_init_pool_worker,
                             initargs=_worker_args(*self.args))
        yield from self.pool.imap_unordered(_pool_job, jobs)
        self.pool.close()
        self.pool.join()
        self.pool = None

    def map_tasks(self, fn, items: Iterable) -> list:
        return [fn(x) for x in items]

    def close(self, graceful: bool = True) -> None:
        """End the workers: stopped or failed runs terminate the pool (its scenes in flight are
        lost, their temp folders removed by the caller) instead of waiting for it."""
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None
        if self.worker is not None:
            self.worker.close()
            self.worker = None


class RayExecutor:
    """Scenes as tasks on Ray actors (one Blender session each), retried when a worker dies."""

    name = "ray"

    def __init__(self, cfg: Config, man: Manifest, pools: dict, out: Path, check: bool, verbose: bool, workers: int,
                 address: str | None = None):
        import ray

        self.ray = ray
        self.tmp = self.watcher = None
        if not ray.is_initialized():
            kw = {"address": address, "include_dashboard": False, "log_to_driver": verbose,
                  "logging_level": logging.WARNING}
            if address is None:  # a private local cluster: its session files go to a temp folder we remove
                # Ray's socket paths must stay under 107 characters: a long TMPDIR falls back to /tmp
                self.tmp = private_tmpdir("ray", None if len(tempfile.gettempdir()) < 48 else "/tmp")
                self.watcher = watch_folder(self.tmp)  # the cluster goes with this process, however it ends
                kw.update(num_cpus=workers, _temp_dir=self.tmp)
            ray.init(**kw)
            reclaim_signals()  # Ray's core worker installs its own SIGTERM handler in this process
        self.workers = workers if address is None else max(1, int(ray.cluster_resources().get("CPU", workers)))
        self.args = _worker_args(cfg, man, pools, out, check, verbose)
        self.actors = []

    def _actors(self, n: int):
        if not self.actors:
            cls = self.ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(_RayWorker)
            self.actors = [cls.remote(*self.args) for _ in range(n)]
        return self.actors

    def run(self, jobs: list) -> Iterator[SceneResult]:
        from ray.util import ActorPool

        if not jobs:
            return
        pool = ActorPool(self._actors(min(self.workers, len(jobs))))
        try:
            yield from pool.map_unordered(lambda a, job: a.run.remote(*job), jobs)
        except self.ray.exceptions.RayTaskError as e:
            if isinstance(e.cause, OSError) and e.cause.errno == errno.ENOSPC:
                raise DiskFull.of(e.cause) from None
            raise

    def pids(self) -> list[int]:
        return self.ray.get([a.pid.remote() for a in self.actors])

    def map_tasks(self, fn, items: Iterable) -> list:
        """``fn`` over ``items`` as Ray tasks (retried when a worker dies), in order. The scene
        actors go first: they hold a CPU each, and the tasks would wait for them for ever."""
        self._close_actors()
        task = self.ray.remote(num_cpus=1, max_retries=-1)(fn)
        return self.ray.get([task.remote(x) for x in items])

    def _close_actors(self, graceful: bool = True) -> None:
        """Close each actor's Blender session, then kill it; not graceful: kill at once (a close
        would wait behind the scene the actor is rendering)."""
        for a in self.actors:
            if graceful:
                try:
                    self.ray.get(a.close.remote(), timeout=30)
                except Exception:  # an actor that is gone has nothing to close
                    pass
            self.ray.kill(a)
        self.actors = []

    def close(self, graceful: bool = True) -> None:
        self._close_actors(graceful)
        if self.tmp is not None:
            import shutil

            self.ray.shutdown()
            release(self.watcher)
            shutil.rmtree(self.tmp, ignore_errors=True)


class _RayWorker:
    def __init__(self, *args):
        _init_pool_worker(*args)

    def run(self, split, index):
        return _WORKER.safe_run(split, index)

    def pid(self):
        return os.getpid()

    def close(self):
        _WORKER.close()


def make_executor(kind: str, cfg: Config, man: Manifest, pools: dict, out: Path, check: bool = False,
                  verbose: bool = True, workers: int | None = None, address: str | None = None):
    workers = workers or cfg.workers
    if kind == "local":
        return LocalExecutor(cfg, man, pools, out, check, verbose, workers)
    if kind == "ray":
        return RayExecutor(cfg, man, pools, out, check, verbose, workers, address)
    raise ValueError(f"unknown executor {kind!r}; choose local or ray")
