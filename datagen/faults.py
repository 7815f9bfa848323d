"""Crash points for testing that a run killed anywhere resumes to the same dataset.

The pipeline calls ``checkpoint(tag)`` at the moments a crash could hurt: after each file
of a frame, when a scene folder is renamed into place, while the caches and
``dataset.json`` are written. With no ``DATAGEN_*`` variable set (always, outside tests) it
only counts. A fault at an exact, reproducible moment instead of a sleep and a race:

- ``DATAGEN_KILL_AT=N`` SIGKILLs the process at its N-th checkpoint, ``tag:N`` at the N-th
  checkpoint of that tag;
- ``DATAGEN_KILL_ONCE=FILE`` with it: only the first process to get there dies (it creates
  FILE), so a worker that is restarted and retried does not die again;
- ``DATAGEN_ENOSPC_AT=tag:N`` raises "no space left on the device" there instead;
- ``DATAGEN_SIGNAL_AT=SIG:tag:N`` (``TERM:12``, ``INT:frame_file:3``) sends SIGSIG to the run's
  driver there (``DATAGEN_KILL_ONCE`` as above: only the first process to get there sends);
- ``DATAGEN_TRACE=FILE`` appends ``pid tag`` for every checkpoint (where a kill landed).
"""
from __future__ import annotations

import errno
import os
import signal
from collections import Counter

KILL, KILL_ONCE, ENOSPC, TRACE = "DATAGEN_KILL_AT", "DATAGEN_KILL_ONCE", "DATAGEN_ENOSPC_AT", "DATAGEN_TRACE"
SIGNAL, DRIVER = "DATAGEN_SIGNAL_AT", "DATAGEN_DRIVER_PID"
_counts: Counter = Counter()


def _target(var: str) -> tuple[str | None, int] | None:
    spec = os.environ.get(var)
    if not spec:
        return None
    tag, _, n = spec.rpartition(":")
    return (tag or None), int(n)


def _first_to_claim(path: str) -> bool:
    try:
        os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        return True
    except FileExistsError:
        return False


def mark_driver() -> None:
    """The run's driver calls this: its workers (which inherit the variable) know whom to signal."""
    if os.environ.get(SIGNAL):
        os.environ[DRIVER] = str(os.getpid())


def _signal_target() -> tuple[int, str | None, int] | None:
    spec = os.environ.get(SIGNAL)
    if not spec:
        return None
    name, _, rest = spec.partition(":")
    tag, _, n = rest.rpartition(":")
    return getattr(signal, f"SIG{name}"), (tag or None), int(n)


def _claimed() -> bool:
    once = os.environ.get(KILL_ONCE)
    return not once or _first_to_claim(once)


def checkpoint(tag: str) -> None:
    _counts[tag] += 1
    _counts[None] += 1
    trace = os.environ.get(TRACE)
    if trace:
        with open(trace, "a") as f:
            f.write(f"{os.getpid()} {tag}\n")
    kill = _target(KILL)
    if kill is not None and _counts[kill[0]] == kill[1] and _claimed():
        os.kill(os.getpid(), signal.SIGKILL)
    sig = _signal_target()
    if sig is not None and _counts[sig[1]] == sig[2] and _claimed():
        os.kill(int(os.environ.get(DRIVER, os.getpid())), sig[0])
    full = _target(ENOSPC)
    if full is not None and _counts[full[0]] == full[1]:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), f"<{tag} {full[1]}>")
