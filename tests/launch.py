"""Run a command as a child subreaper, so that every process it leaves behind becomes ours.

    python tests/launch.py REPORT GRACE [--signal SIG --after SECONDS|PATH] -- CMD...

Linux gives the orphans of a subreaper's descendants to the subreaper instead of init: once
CMD has exited, whatever of its process tree still runs is a child here, however it was
started (a pool worker, a Ray raylet or actor, a daemon of its own session). The launcher
waits up to GRACE seconds for them to end, kills any that did not, and writes REPORT (JSON):
CMD's exit code, the command lines of the processes seen after it exited, how long they took
to go (all, and each: the last moment it was seen), and those it had to kill. ``--signal`` sends SIG to CMD after SECONDS, or as soon as
PATH (a glob) matches (a moment the product's own fault hooks do not choose). CMD starts with
the stop signals at their defaults, as from a terminal, whatever this process inherited (a
runner's ``nohup``, or a non-interactive shell's ``&``, which ignore SIGHUP or SIGINT, and an
ignored signal stays ignored in the product).
"""
from __future__ import annotations

import ctypes
import glob
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

PR_SET_CHILD_SUBREAPER = 36


def children() -> dict[int, str]:
    out = {}
    for d in Path("/proc").glob("[0-9]*"):
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == os.getpid() and fields[0] != "Z":
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:200]
        except OSError:
            continue
    return out


def reap() -> None:
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return


def send_later(proc: subprocess.Popen, sig: int, after: str) -> None:
    try:
        time.sleep(float(after))
    except ValueError:
        while not glob.glob(after) and proc.poll() is None:
            time.sleep(0.02)
    if proc.poll() is None:
        proc.send_signal(sig)


def default_stop_signals() -> None:
    for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)


def main(argv: list[str]) -> int:
    report, grace = Path(argv[0]), float(argv[1])
    sig, after = None, "0"
    rest = argv[2:]
    if rest[0] == "--signal":
        sig, after, rest = getattr(signal, f"SIG{rest[1]}"), rest[3], rest[4:]
    cmd = rest[1:] if rest[0] == "--" else rest
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1)
    proc = subprocess.Popen(cmd, preexec_fn=default_stop_signals)
    if sig is not None:
        threading.Thread(target=send_later, args=(proc, sig, after), daemon=True).start()
    rc = proc.wait()
    t0 = time.monotonic()
    seen: dict[int, str] = {}
    last_seen: dict[int, float] = {}
    while True:
        reap()
        kids = children()
        seen.update(kids)
        last_seen.update((pid, time.monotonic() - t0) for pid in kids)
        if not kids or time.monotonic() - t0 > grace:
            break
        time.sleep(0.05)
    gone_after = time.monotonic() - t0
    killed = children()
    for pid in killed:
        os.kill(pid, signal.SIGKILL)
    time.sleep(0.2)
    reap()
    report.write_text(json.dumps({"rc": rc, "seen": sorted(seen.values()), "gone_after_s": gone_after,
                                  "gone": sorted([seen[pid], last_seen[pid]] for pid in seen),
                                  "killed": sorted(killed.values())}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
