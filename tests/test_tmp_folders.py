"""Our temp folders outlive no process: a killed worker's folder goes, a running one's stays.

A killed Ray actor whose raylet died first is reparented, and stays a zombie until its new parent
reaps it (a subreaper, or a container's init, may do so late or never): it is gone all the same.
"""
import subprocess
import sys
import time
from pathlib import Path

from datagen.fileio import clean_dead_tmp
from datagen.stopping import end_holders, holders


def _state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]


def test_a_zombies_temp_folder_is_removed_and_a_running_processs_is_kept(tmp_path):
    zombie = subprocess.Popen([sys.executable, "-c", "pass"])
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        deadline = time.monotonic() + 30
        while _state(zombie.pid) != "Z" and time.monotonic() < deadline:
            time.sleep(0.02)
        assert _state(zombie.pid) == "Z"  # exited, not reaped: kill(pid, 0) still succeeds
        dead, alive = tmp_path / f"datagen-render-{zombie.pid}-a", tmp_path / f"datagen-render-{running.pid}-b"
        dead.mkdir(), alive.mkdir()
        assert clean_dead_tmp(tmp_path) == 1
        assert not dead.exists() and alive.exists()
    finally:
        running.kill()
        running.wait(), zombie.wait()


def test_end_holders_returns_once_no_process_holds_the_folder(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], cwd=tmp_path) for _ in range(3)]
    try:
        deadline = time.monotonic() + 30
        while len(holders(tmp_path)) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sorted(holders(tmp_path)) == sorted(p.pid for p in procs)
        end_holders(tmp_path)
        assert holders(tmp_path) == []
        assert all(p.wait(timeout=10) == -9 for p in procs)
    finally:
        for p in procs:
            p.kill()


def test_a_process_opening_and_closing_files_is_always_a_holder(tmp_path):
    """One starting up opens and closes files all the time: a file closed between listing its
    files and reading one must not hide the process (its working folder holds it all the same)."""
    churn = "import os\nwhile True:\n    fds = [os.open('/proc/self/stat', os.O_RDONLY) for _ in range(64)]\n    [os.close(f) for f in fds]\n"
    proc = subprocess.Popen([sys.executable, "-c", churn], cwd=tmp_path)
    try:
        deadline = time.monotonic() + 30
        while not holders(tmp_path) and time.monotonic() < deadline:
            time.sleep(0.02)
        missed = sum(proc.pid not in holders(tmp_path) for _ in range(300))
        assert missed == 0, f"missed in {missed} of 300 looks"
    finally:
        proc.kill()
        proc.wait()
