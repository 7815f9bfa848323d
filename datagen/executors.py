"""Where scene jobs run: in this process, a local process pool, or a Ray cluster.

Executors only schedule: the scene job itself (sample, render, export, check, finish) is
job.py's ``SceneWorker``, one per worker process -- its ``WorkerSetup`` and one Blender
session -- for many scenes. Blender's own output goes to ``<out>/logs/worker-<pid>.log``
unless ``verbose``.

- ``local``: ``workers`` processes (spawned; one runs in this process).
- ``ray``: one Ray actor per worker (``--address auto`` or ``HOST:PORT`` joins a cluster,
  none starts a local one with a worker per core). A worker that dies (SIGKILL, OOM) is
  restarted and its scene retried; the dead one's half-written scene folder is hidden
  (``.tmp-``) and removed at the end of the run.
"""
from __future__ import annotations

import errno
import logging
import multiprocessing as mp
import os
import tempfile
from typing import Iterable, Iterator

from .fileio import private_tmpdir
from .job import DiskFull, SceneResult, SceneWorker, WorkerSetup
from .stopping import as_worker, reclaim_signals, release, watch_folder

log = logging.getLogger("datagen")

_WORKER: SceneWorker | None = None


def _init_pool_worker(*payload) -> None:
    global _WORKER
    from .native import drop_inherited_blender_paths

    as_worker()
    drop_inherited_blender_paths()
    logging.getLogger("bpy").setLevel(logging.WARNING)
    import atexit

    _WORKER = SceneWorker(WorkerSetup.from_payload(*payload))
    atexit.register(_WORKER.close)


def _pool_job(job) -> SceneResult:
    return _WORKER.safe_run(*job)


class LocalExecutor:
    """Scenes in this process (one worker) or in a pool of spawned processes that die with it."""

    name = "local"

    def __init__(self, setup: WorkerSetup, workers: int):
        self.setup = setup
        self.workers = workers
        self.pool = None
        self.worker = None

    def run(self, jobs: list) -> Iterator[SceneResult]:
        if self.workers <= 1 or len(jobs) <= 1:
            self.worker = SceneWorker(self.setup)
            for job in jobs:
                yield self.worker.safe_run(*job)
            self.worker.close()
            self.worker = None
            return
        ctx = mp.get_context("spawn")
        self.pool = ctx.Pool(min(self.workers, len(jobs)), initializer=_init_pool_worker,
                             initargs=self.setup.payload())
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

    def __init__(self, setup: WorkerSetup, workers: int, address: str | None = None):
        import ray

        self.ray = ray
        self.tmp = self.watcher = None
        if not ray.is_initialized():
            kw = {"address": address, "include_dashboard": False, "log_to_driver": setup.verbose,
                  "logging_level": logging.WARNING}
            if address is None:  # a private local cluster: its session files go to a temp folder we remove
                # Ray's socket paths must stay under 107 characters: a long TMPDIR falls back to /tmp
                self.tmp = private_tmpdir("ray", None if len(tempfile.gettempdir()) < 48 else "/tmp")
                self.watcher = watch_folder(self.tmp)  # the cluster goes with this process, however it ends
                kw.update(num_cpus=workers, _temp_dir=self.tmp)
            ray.init(**kw)
            reclaim_signals()  # Ray's core worker installs its own SIGTERM handler in this process
        self.workers = workers if address is None else max(1, int(ray.cluster_resources().get("CPU", workers)))
        self.payload = setup.payload()
        self.actors = []

    def _actors(self, n: int):
        if not self.actors:
            cls = self.ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(_RayWorker)
            self.actors = [cls.remote(*self.payload) for _ in range(n)]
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
    def __init__(self, *payload):
        _init_pool_worker(*payload)

    def run(self, split, index):
        return _WORKER.safe_run(split, index)

    def pid(self):
        return os.getpid()

    def close(self):
        _WORKER.close()


def make_executor(kind: str, setup: WorkerSetup, workers: int | None = None, address: str | None = None):
    workers = workers or setup.cfg.workers
    if kind == "local":
        return LocalExecutor(setup, workers)
    if kind == "ray":
        return RayExecutor(setup, workers, address)
    raise ValueError(f"unknown executor {kind!r}; choose local or ray")
