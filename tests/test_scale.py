"""Scale and faults: executors, shards, killed workers and runs, damaged caches, a full disk, a lock."""
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from datagen.fileio import OutputLock, OutputLocked, names_file

from conftest import REPO

pytestmark = pytest.mark.heavy
CONFIG = str(REPO / "configs" / "test.yaml")


def dataset_files(root):
    """sha256 of every file of a dataset, dataset.json without its ``runs`` log; logs/ left out."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if not p.is_file() or rel.startswith("logs/"):
            continue
        if rel == "dataset.json":
            d = json.loads(p.read_text())
            d.pop("runs")
            out[rel] = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
        else:
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def assert_same_dataset(a, b):
    fa, fb = dataset_files(a), dataset_files(b)
    assert fa.keys() == fb.keys(), sorted(set(fa) ^ set(fb))[:10]
    differ = [k for k in fa if fa[k] != fb[k]]
    assert not differ, differ[:10]
    assert len(fa) > 50


def datagen(*args, env=None, tmpdir=None):
    e = {**os.environ, **(env or {})}
    if tmpdir is not None:
        e["TMPDIR"] = str(tmpdir)
    return subprocess.run([sys.executable, "-m", "datagen", *map(str, args)], cwd=REPO, capture_output=True, text=True,
                          env=e)


def generate(out, cache_dir, *extra, **kw):
    return datagen("generate", "--config", CONFIG, "--out", out, "--no-progress", "--cache-dir", cache_dir, *extra, **kw)


def no_leftovers(out, tmpdir=None):
    hidden = [p for p in out.rglob(".*")]
    assert not hidden, hidden[:5]
    if tmpdir is not None:
        assert not list(tmpdir.iterdir()), list(tmpdir.iterdir())[:5]


def test_ray_and_two_merged_shards_give_the_local_files(tiny_dataset, cache_dir, tmp_path):
    ray_out = tmp_path / "ray"
    r = generate(ray_out, cache_dir, "--executor", "ray", "--workers", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    run = json.loads((ray_out / "dataset.json").read_text())["runs"][-1]
    assert run["executor"] == "ray" and run["workers_used"] == 2 and run["frames"] == 6
    assert_same_dataset(tiny_dataset, ray_out)
    assert list((ray_out / "logs").glob("worker-*.log"))  # Blender's chatter went to the logs
    assert "Saved:" not in r.stdout + r.stderr

    shards = [tmp_path / f"shard{i}" for i in range(2)]
    for i, s in enumerate(shards):
        r = generate(s, cache_dir, "--shard", f"{i}/2")
        assert r.returncode == 0, r.stderr[-3000:]
    counts = [json.loads((s / "dataset.json").read_text())["splits"] for s in shards]
    assert sum(c.get("trainval", {}).get("frames", 0) for c in counts) == 4
    merged = tmp_path / "merged"
    r = datagen("merge", merged, *shards)
    assert r.returncode == 0, r.stderr[-3000:]
    assert_same_dataset(tiny_dataset, merged)
    assert len(json.loads((merged / "dataset.json").read_text())["runs"]) == 2
    no_leftovers(merged)


def test_a_ray_worker_killed_mid_scene_is_retried(tiny_dataset, cache_dir, tmp_path):
    out, marker = tmp_path / "out", tmp_path / "killed-once"
    r = generate(out, cache_dir, "--executor", "ray", "--workers", "2",
                 env={"DATAGEN_KILL_AT": "frame_file:3", "DATAGEN_KILL_ONCE": str(marker)})
    assert r.returncode == 0, r.stderr[-3000:]
    assert marker.exists()  # a worker did die half-way through its first scene
    assert_same_dataset(tiny_dataset, out)
    no_leftovers(out)


def test_six_random_kills_resumed_give_the_uninterrupted_dataset(tmp_path):
    """A fresh cache, so kills land while caching models and HDR maps, rendering, exporting
    frames and shapes, and writing dataset.json. A chain: a run killed at a random moment, a
    --resume killed again at a random moment of what is left, a --resume to the end, compared
    with the uninterrupted run; then the next chain starts afresh."""
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    ref, out, trace, cache = tmp_path / "ref", tmp_path / "out", tmp_path / "trace", tmp_path / "cache"
    r = generate(ref, tmp_path / "ref-cache", env={"DATAGEN_TRACE": str(trace)}, tmpdir=tmpdir)
    assert r.returncode == 0, r.stderr[-3000:]
    tags = [line.split()[1] for line in trace.read_text().splitlines()]
    moments = len(tags)
    trace.unlink()
    rng = np.random.default_rng(7)
    # each chain's first kill at a random moment of the next stage in turn (the frames' files, maps
    # included, are most of the moments: drawn uniformly, kills piled up there), its second anywhere
    stages = list(dict.fromkeys(tags))
    kills, where, chain = 0, [], 0
    while kills < 6:
        left = moments
        for k in range(2):
            stage = stages[chain % len(stages)]
            n = (1 + int(rng.choice([i for i, t in enumerate(tags) if t == stage]))) if k == 0 else \
                int(rng.integers(1, left + 1))
            args = ["--resume"] if out.exists() else []
            r = generate(out, cache, *args, env={"DATAGEN_KILL_AT": str(n), "DATAGEN_TRACE": str(trace)}, tmpdir=tmpdir)
            passed = trace.read_text().splitlines()
            trace.unlink()
            if r.returncode != -signal.SIGKILL:
                assert r.returncode == 0, r.stderr[-3000:]
                break
            kills += 1
            where.append(passed[-1].split()[1])
            left = max(1, left - len(passed))
        r = generate(out, cache, "--resume", tmpdir=tmpdir)
        assert r.returncode == 0, r.stderr[-3000:]
        assert_same_dataset(ref, out)
        no_leftovers(out, tmpdir)
        shutil.rmtree(out)
        shutil.rmtree(cache)
        chain += 1
    assert len(set(where)) >= 3, where  # the kills spread over the stages


def test_damaged_cache_entries_are_rebuilt_and_change_nothing(tiny_dataset, cache_dir, tmp_path):
    cache = tmp_path / "cache"
    shutil.copytree(cache_dir, cache)
    # entries this config's run reads (the session cache also holds other tests' models and pools)
    asset = json.loads(next(tiny_dataset.glob("assets/*/asset.json")).read_text())
    hdr = json.loads((tiny_dataset / "dataset.json").read_text())["lighting"]["trainval"][0]["path"]
    victims = [next(cache.glob(f"shapes/*/{asset['shape_key']}/parts/0/occupancy.npz")),
               next((cache / asset["model_path"].split(":", 1)[1]).glob("textured_objs/*.obj")),
               cache / hdr.split(":", 1)[1]]
    whole = {v: v.read_bytes() for v in victims}
    for v in victims:
        v.write_bytes(whole[v][: len(whole[v]) // 2])
    out = tmp_path / "out"
    r = generate(out, cache)
    assert r.returncode == 0, r.stderr[-3000:]
    for v in victims:
        assert v.read_bytes() == whole[v], v  # rebuilt, byte for byte
    assert_same_dataset(tiny_dataset, out)


def test_a_full_disk_stops_the_run_with_one_line_and_keeps_finished_scenes(tiny_dataset, cache_dir, tmp_path):
    out = tmp_path / "out"
    from datagen.config import load_config
    from datagen.layout import FRAME_FILES

    cfg = load_config(REPO / "configs" / "test.yaml")
    per_scene = cfg.camera.per_scene * (len(FRAME_FILES) + len(cfg.maps))  # frame_file moments of a scene
    r = generate(out, cache_dir, env={"DATAGEN_ENOSPC_AT": f"frame_file:{per_scene + 4}"})  # in the second scene
    assert r.returncode == 3, r.stderr[-3000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no space left on the device" in lines[0] and "--resume" in lines[0], lines
    finished = [d.name for d in (out / "trainval").iterdir()]
    assert finished == ["000000"]
    tmpdir = tmp_path / "tmp"  # and a temp folder a killed worker left, which the next run removes
    gone = subprocess.Popen(["true"])
    gone.wait()
    (tmpdir / f"datagen-render-{gone.pid}-x").mkdir(parents=True)
    r = generate(out, cache_dir, "--resume", tmpdir=tmpdir)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"removed 1 temp folders of processes that are gone from {tmpdir}" in r.stderr, r.stderr[-2000:]
    assert "unfinished files" not in r.stderr  # the full disk's run left nothing half-written in OUT
    no_leftovers(out, tmpdir)
    assert_same_dataset(tiny_dataset, out)


def test_a_second_run_on_a_locked_output_fails_with_one_line(tmp_path, cache_dir):
    out = tmp_path / "out"
    with OutputLock(out):
        r = generate(out, cache_dir, "--resume")
        assert (out / ".datagen.lock").exists()
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "being written by another datagen run" in lines[0], lines
    assert not (out / ".datagen.lock").exists() and not (out / "trainval").exists()


def test_a_lock_file_removed_as_its_holder_let_go_is_not_taken_for_the_lock(tmp_path):
    """A run that opened the lock file just before its holder removed it and let go can lock that
    removed file; a third run meanwhile locks the new file at the path. The second must see that
    the path no longer names its file (OutputLock then opens the path again, and is refused)."""
    import fcntl
    import os

    first = OutputLock(tmp_path).__enter__()
    opened = os.open(first.path, os.O_RDWR)  # the second run, before the holder lets go
    assert names_file(first.path, opened)
    first.__exit__()
    third = OutputLock(tmp_path).__enter__()
    fcntl.flock(opened, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the removed file's lock is free
    assert not names_file(first.path, opened)
    os.close(opened)
    with pytest.raises(OutputLocked, match=f"pid {os.getpid()}"):
        OutputLock(tmp_path).__enter__()
    third.__exit__()
    assert not first.path.exists()
