"""Stopping a run: signals in the driver, parent death in the workers, a dead run's processes.

- The driver turns SIGTERM, SIGINT and SIGHUP into ``Stopped`` (``stop_on_signals``), raised
  where its main thread is, so the normal unwinding stops the executor's workers, removes
  temp folders and releases the lock; a second signal while it stops kills its child
  processes and exits at once.
- ``deferred()``: within it a stop signal is noted and raised at its end, for calls into native
  code that a Python exception must not cross (Ray's core worker: ``Stopped`` raised inside
  its ``wait`` or its start-up gave a ``SystemError`` or a segfault at exit).
- Every worker process calls ``as_worker()`` first: it dies with its parent (Linux's
  parent-death signal, and a thread that watches the parent's pid), and leaves the
  terminal's SIGINT and SIGHUP to the driver, which stops it in order.
- ``holders(folder)``: processes with a file open (or their working folder) under a folder,
  which is how a Ray cluster's processes are found (their session folder) when the driver
  that owned them is gone (``watch_folder``, ``fileio.clean_dead_tmp``).
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
_PR_SET_PDEATHSIG = 1
_spared: set[int] = set()  # children a second signal leaves alone (the folder watchers)
_handlers: list = []  # (handler, the signals it governs) of the innermost stop_on_signals block
_deferring: list = []  # the handler of the deferred block in force, if any


class Stopped(BaseException):
    """A stop signal reached the driver (a BaseException, so no ``except Exception`` swallows it)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def child_pids(pid: int | None = None) -> list[int]:
    """The live child processes of ``pid`` (default: this process), from /proc."""
    pid = os.getpid() if pid is None else pid
    out = []
    for d in Path("/proc").glob("[0-9]*"):
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(d.name))
    return out


def kill_children() -> None:
    for pid in child_pids():
        if pid not in _spared:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def governed(handlers: dict) -> tuple[int, ...]:
    """The stop signals a handler may take over: those not ignored (``handlers``: each signal's
    handler now, from ``signal.getsignal``)."""
    return tuple(s for s in STOP_SIGNALS if handlers[s] is not signal.SIG_IGN)


def _exit_at_once(signum: int) -> None:
    """A second stop signal: the children killed, this process gone, no unwinding."""
    kill_children()
    os._exit(128 + signum)


@contextmanager
def stop_on_signals():
    """Within the block, a stop signal raises ``Stopped``; a second one kills the children and exits.
    A signal ignored on entry stays ignored (``nohup``'s SIGHUP, a worker's SIGINT)."""
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    first: list[int] = []

    def handler(signum, frame):
        if first:
            _exit_at_once(signum)
        first.append(signum)
        raise Stopped(signum)

    _handlers.append((handler, governed(previous)))
    reclaim_signals()
    try:
        yield
    finally:
        _handlers.pop()
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def deferred():
    """Within the block a stop signal is noted, not raised; it is raised (as ``Stopped``) when the
    block ends, after the stop handler is installed again. A second signal still exits at once.
    Outside ``stop_on_signals``, or inside another deferred block, it adds nothing."""
    if not _handlers or _deferring:
        yield
        return
    noted: list[int] = []

    def note(signum, frame):
        if noted:  # a second signal: as the stop handler's
            _exit_at_once(signum)
        noted.append(signum)

    _deferring.append(note)
    try:
        reclaim_signals()
        yield
    finally:
        _deferring.pop()
        reclaim_signals()
    if noted:
        _handlers[-1][0](noted[0], None)


def reclaim_signals() -> None:
    """Install the stop handler again: a native library (Ray's core worker) may have replaced it
    below Python, where ``signal.getsignal`` does not see it."""
    if _handlers:
        handler, signals = _handlers[-1]
        for s in signals:
            signal.signal(s, (_deferring or [handler])[-1])


def as_worker() -> None:
    """Make this process a worker that cannot outlive its parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before the parent-death signal was set
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="watch-parent").start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(1)


def holders(folder: Path, spare=()) -> list[int]:
    """Processes (but this one and ``spare``) with a file or their working folder under ``folder``."""
    folder = str(Path(folder).resolve())
    skip = {os.getpid(), *spare}
    out = []
    for d in Path("/proc").glob("[0-9]*"):
        if int(d.name) not in skip and any(x == folder or x.startswith(folder + os.sep) for x in _links(d)):
            out.append(int(d.name))
    return out


def _links(proc: Path) -> list[str]:
    """A process's working folder and open files; a file it closes while they are read is left out,
    not the process (one starting up opens and closes files all the time)."""
    links = []
    for f in [proc / "cwd", *_fds(proc)]:
        try:
            links.append(os.readlink(f))
        except OSError:
            pass
    return links


def _fds(proc: Path) -> list[Path]:
    try:
        return list((proc / "fd").iterdir())
    except OSError:  # gone, or not ours to read
        return []


def kill_holders(folder: Path, spare=()) -> int:
    """SIGKILL every process (but ``spare``) holding something under ``folder``; returns how many."""
    pids = holders(folder, spare)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return len(pids)


def watch_folder(folder: Path) -> subprocess.Popen:
    """A watcher process that, when this process ends in any way (its pipe closes), kills the
    processes still holding ``folder`` and removes it: a private Ray cluster whose driver was
    SIGKILLed leaves nothing. Call ``release`` on a normal end."""
    proc = subprocess.Popen([sys.executable, "-m", "datagen.stopping", str(folder), str(os.getpid())],
                            stdin=subprocess.PIPE,
                            start_new_session=True)
    _spared.add(proc.pid)
    return proc


def release(watcher: subprocess.Popen) -> None:
    watcher.stdin.close()
    try:
        watcher.wait(timeout=30)
    except subprocess.TimeoutExpired:
        watcher.kill()
    _spared.discard(watcher.pid)


def _watcher_main(folder: str, owner: int) -> None:
    import shutil

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    sys.stdin.buffer.read()  # returns when the owner closes the pipe or dies
    end_holders(Path(folder), spare=(owner,))
    shutil.rmtree(folder, ignore_errors=True)


def end_holders(folder: Path, spare=(), timeout: float = 20.0) -> None:
    """SIGKILL the holders of ``folder`` until none is left: a killed process holds its files until
    it has exited (seconds on a loaded machine), and one may start another while we kill."""
    deadline = time.monotonic() + timeout
    while kill_holders(folder, spare) and time.monotonic() < deadline:
        time.sleep(0.1)


if __name__ == "__main__":
    _watcher_main(sys.argv[1], int(sys.argv[2]))
