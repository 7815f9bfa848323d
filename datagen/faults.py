"""Crash points for testing that a run killed anywhere resumes to the same dataset.

The pipeline calls ``checkpoint(tag)`` at the moments a crash could hurt: after each file
of a frame, when a scene folder is renamed into place, while the shape cache and
``dataset.json`` are written. With ``DATAGEN_KILL_AT`` unset (always, outside tests) it
only counts. ``DATAGEN_KILL_AT=N`` makes the process SIGKILL itself at its N-th
checkpoint, ``DATAGEN_KILL_AT=tag:N`` at the N-th checkpoint of that tag: a kill at an
exact, reproducible moment instead of a sleep and a race.
"""
from __future__ import annotations

import os
import signal
from collections import Counter

ENV = "DATAGEN_KILL_AT"
_counts: Counter = Counter()


def _target() -> tuple[str | None, int] | None:
    spec = os.environ.get(ENV)
    if not spec:
        return None
    tag, _, n = spec.rpartition(":")
    return (tag or None), int(n)


def checkpoint(tag: str) -> None:
    target = _target()
    _counts[tag] += 1
    _counts[None] += 1
    if target is not None and _counts[target[0]] == target[1]:
        os.kill(os.getpid(), signal.SIGKILL)
