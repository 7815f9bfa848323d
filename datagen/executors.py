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
import signal
import tempfile
from contextlib import contextmanager
from typing import Iterable, Iterator

from .fileio import private_tmpdir
from .job import DiskFull, SceneResult, SceneWorker, WorkerSetup
from .stopping import Stopped, as_worker, deferred, release, watch_folder

log = logging.getLogger("datagen")

_WORKER: SceneWorker | None = None
POLL_S = 0.5  # a Ray wait's longest: how soon a stop signal is taken in the driver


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
        os.environ.setdefault("RAY_DISABLE_FAILURE_SIGNAL_HANDLER", "1")  # read at import: see _start
        import ray

        self.ray = ray
        self.tmp = self.watcher = None
        self.actors = []
        try:
            with deferred():  # its end installs the stop handler again: ray.init replaces SIGTERM's
                if not ray.is_initialized():
                    self._start(setup, workers, address)
                cpus = ray.cluster_resources().get("CPU", workers)
        except BaseException:  # a stop or a failed start: the private cluster goes
            self.close(graceful=False)
            raise
        self.workers = workers if address is None else max(1, int(cpus))
        self.payload = setup.payload()

    def _start(self, setup: WorkerSetup, workers: int, address: str | None) -> None:
        """``ray.init``, a stop signal noted while it runs (``deferred``): Ray's own SIGTERM handler
        (``sys.exit``, raised inside its start-up, a segfault at exit) is not installed, nor its
        native crash handler (an abort on SIGTERM)."""
        kw = {"address": address, "include_dashboard": False, "log_to_driver": setup.verbose,
              "logging_level": logging.WARNING}
        if address is None:  # a private local cluster: its session files go to a temp folder we remove
            # Ray's socket paths must stay under 107 characters: a long TMPDIR falls back to /tmp
            self.tmp = private_tmpdir("ray", None if len(tempfile.gettempdir()) < 48 else "/tmp")
            self.watcher = watch_folder(self.tmp)  # the cluster goes with this process, however it ends
            kw.update(num_cpus=workers, _temp_dir=self.tmp)
        try:
            with _ray_keeps_sigterm(self.ray):
                self.ray.init(**kw)
        except SystemExit as e:
            if e.code != signal.SIGTERM:
                raise
            raise Stopped(signal.SIGTERM) from None

    def _actors(self, n: int):
        if not self.actors:
            cls = self.ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(_RayWorker)
            self.actors = [cls.remote(*self.payload) for _ in range(n)]
        return self.actors

    def run(self, jobs: list) -> Iterator[SceneResult]:
        from ray.util import ActorPool

        if not jobs:
            return
        with deferred():
            pool = ActorPool(self._actors(min(self.workers, len(jobs))))
            for job in jobs:
                pool.submit(lambda a, job: a.run.remote(*job), job)
        try:
            while pool.has_next():
                yield self._polled(lambda: pool.get_next_unordered(timeout=POLL_S), TimeoutError)
        except self.ray.exceptions.RayTaskError as e:
            if isinstance(e.cause, OSError) and e.cause.errno == errno.ENOSPC:
                raise DiskFull.of(e.cause) from None
            raise

    def _polled(self, call, timeout_error):
        """``call()`` (a Ray wait of ``POLL_S``) until it does not time out, a stop signal taken
        between calls, never inside Ray's native code."""
        while True:
            with deferred():
                try:
                    return call()
                except timeout_error:
                    pass

    def _get(self, refs: list):
        return self._polled(lambda: self.ray.get(refs, timeout=POLL_S), self.ray.exceptions.GetTimeoutError)

    def pids(self) -> list[int]:
        return self._get([a.pid.remote() for a in self.actors])

    def map_tasks(self, fn, items: Iterable) -> list:
        """``fn`` over ``items`` as Ray tasks (retried when a worker dies), in order. The scene
        actors go first: they hold a CPU each, and the tasks would wait for them for ever."""
        with deferred():
            self._close_actors()
            task = self.ray.remote(num_cpus=1, max_retries=-1)(fn)
            refs = [task.remote(x) for x in items]
        return self._get(refs)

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
        with deferred():
            self._close_actors(graceful)
            if self.tmp is not None:
                import shutil

                self.ray.shutdown()
                release(self.watcher)
                shutil.rmtree(self.tmp, ignore_errors=True)


@contextmanager
def _ray_keeps_sigterm(ray):
    """Ray's ``set_sigterm_handler`` made a no-op for the block (where this Ray has one)."""
    utils = getattr(ray._private, "utils", None)
    real = getattr(utils, "set_sigterm_handler", None)
    if real is not None:
        utils.set_sigterm_handler = lambda handler: None
    try:
        yield
    finally:
        if real is not None:
            utils.set_sigterm_handler = real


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
