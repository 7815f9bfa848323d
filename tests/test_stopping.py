"""Stopping a run: signals at random moments, a SIGKILLed driver, resumes with other configs, shard sets.

Every run goes through tests/launch.py, a child subreaper: whatever process a run leaves
behind (pool worker, Blender session, Ray raylet, actor or agent) becomes the launcher's
child, so "nothing left" is checked by pid, independently of how the product finds its workers.
"""
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, needs_fixtures
from test_scale import CONFIG, assert_same_dataset, datagen, no_leftovers

pytestmark = pytest.mark.heavy
LAUNCH = str(REPO / "tests" / "launch.py")


@pytest.fixture
def short_tmp():
    """A short TMPDIR of its own (Ray keeps its sockets there only below 48 characters)."""
    d = Path(tempfile.mkdtemp(prefix="dg-", dir="/tmp"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def launched(report_dir: Path, args, env=None, signal_after=None, grace=15.0, command=("datagen", "generate")):
    """``datagen generate`` (or ``command``) under the launcher; returns the completed process and
    the launcher's report."""
    report = report_dir / f"report-{len(list(report_dir.glob('report-*')))}.json"
    timer = ["--signal", signal_after[0], "--after", str(signal_after[1])] if signal_after else []
    tail = ["--config", CONFIG, "--no-progress"] if command == ("datagen", "generate") else []
    cmd = [sys.executable, LAUNCH, str(report), str(grace), *timer, "--", sys.executable, "-m", *command, *tail,
           *map(str, args)]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return r, json.loads(report.read_text())


def run_env(tmpdir: Path, **extra) -> dict:
    import os

    return {**os.environ, "TMPDIR": str(tmpdir), **{k: str(v) for k, v in extra.items()}}


def assert_stopped_cleanly(r, rep, out, tmpdir):
    assert rep["rc"] in (129, 130, 143), (rep, r.stderr[-2000:])
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("stopped by SIG") and "--resume" in last, r.stderr[-2000:]
    assert not rep["killed"], rep  # every process of the run ended by itself
    no_leftovers(out, tmpdir)  # finished scenes only, no temp folder in OUT or TMPDIR


def interrupt_then_resume(reference, cache_dir, tmp_path, tmpdir, extra, stop):
    """One trial: a run stopped by ``stop`` (a checkpoint-exact signal or one after some seconds),
    then ``--resume`` to the end: the dataset is the uninterrupted one and nothing is left."""
    out = tmp_path / "out"
    shutil.rmtree(out, ignore_errors=True)
    kind, sig, where = stop
    env = run_env(tmpdir)
    if kind == "checkpoint":
        marker = tmp_path / "signalled"
        marker.unlink(missing_ok=True)
        env.update(DATAGEN_SIGNAL_AT=f"{sig}:{where}", DATAGEN_KILL_ONCE=str(marker))
    r, rep = launched(tmp_path, ["--out", out, "--cache-dir", cache_dir, *extra], env=env,
                      signal_after=(sig, where) if kind in ("time", "path") else None)
    if rep["rc"] != 0 or kind == "path":  # a timed signal can come after the run's end, not one on a path
        assert_stopped_cleanly(r, rep, out, tmpdir)
    r, rep = launched(tmp_path, ["--out", out, "--cache-dir", cache_dir, "--resume", *extra], env=run_env(tmpdir))
    assert rep["rc"] == 0, r.stderr[-3000:]
    assert not rep["killed"], rep
    assert_same_dataset(reference, out)
    no_leftovers(out, tmpdir)


def test_signals_at_random_moments_of_a_two_worker_run_resume_to_the_uninterrupted_dataset(
        tiny_dataset, cache_dir, tmp_path, short_tmp):
    rng = np.random.default_rng(30)
    # a 2-worker run on a warm cache passes 22 checkpoints in its busier worker (2 scenes x 11)
    for stop in [("checkpoint", "TERM", int(rng.integers(1, 23))), ("checkpoint", "INT", int(rng.integers(1, 23))),
                 ("checkpoint", "TERM", "dataset_json:1"), ("time", "HUP", round(float(rng.uniform(1, 12)), 2))]:
        interrupt_then_resume(tiny_dataset, cache_dir, tmp_path, short_tmp, ["--workers", "2"], stop)


def test_signals_at_random_moments_of_a_ray_run_resume_to_the_uninterrupted_dataset(
        tiny_dataset, cache_dir, tmp_path, short_tmp):
    rng = np.random.default_rng(31)
    for stop in [("checkpoint", "TERM", int(rng.integers(1, 12))), ("time", "INT", round(float(rng.uniform(4, 20)), 2))]:
        interrupt_then_resume(tiny_dataset, cache_dir, tmp_path, short_tmp, ["--executor", "ray", "--workers", "2"],
                              stop)


def test_a_signal_inside_blender_stops_a_one_worker_run_cleanly(tiny_dataset, cache_dir, tmp_path, short_tmp):
    """A one-worker run renders in the driver, so a stop signal may land inside Blender's native code,
    which calls our Python back: raised there, ``Stopped`` crashed the process without unwinding
    (its temp folders left) or was swallowed (the run went on). The moments: Blender's session
    folder appearing in ours (``import bpy``), and the render's scratch folder (the first build)."""
    out = tmp_path / "out"
    for stop in [("path", "INT", str(short_tmp / "datagen-blender-*" / "blender_*")),
                 ("path", "TERM", str(out / ".tmp-render-*"))]:
        interrupt_then_resume(tiny_dataset, cache_dir, tmp_path, short_tmp, ["--workers", "1"], stop)


# the files a private Ray cluster writes as ray.init goes: its session, the raylet, its agents, the
# driver's own core worker (the moment a stop once crashed the driver at exit), then the actors
RAY_START = ["session_latest", "*/logs/raylet.out", "*/sockets/raylet", "*/logs/runtime_env_agent.out",
             "*/logs/python-core-driver-*", "*/logs/python-core-worker-*"]


def test_signals_at_each_moment_of_a_ray_clusters_start_stop_the_run_cleanly(cache_dir, tmp_path, short_tmp):
    """Ray installs handlers of its own while it starts (SIGTERM: ``sys.exit``, then a native abort):
    a stop signal at any of its steps still ends in the stop line, the stop's exit code, nothing left."""
    for i, milestone in enumerate(RAY_START):
        out = tmp_path / f"out{i}"
        sig = ("INT", "TERM")[i % 2]
        r, rep = launched(tmp_path, ["--out", out, "--cache-dir", cache_dir, "--executor", "ray", "--workers", "2"],
                          env=run_env(short_tmp), signal_after=(sig, f"{short_tmp}/datagen-ray-*/{milestone}"))
        assert rep["rc"] != 0, (milestone, r.stderr[-2000:])  # the signal came before the end
        assert_stopped_cleanly(r, rep, out, short_tmp)


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_a_sigkilled_driver_leaves_no_worker_and_resumes_to_the_same_dataset(tiny_dataset, cache_dir, tmp_path,
                                                                             short_tmp, executor):
    out = tmp_path / "out"
    args = ["--out", out, "--cache-dir", cache_dir, "--executor", executor, "--workers", "2"]
    # SIGKILL once the first scene is in place: the workers are busy with the other two
    r, rep = launched(tmp_path, args, env=run_env(short_tmp), signal_after=("KILL", out / "trainval" / "000000"),
                      grace=20)
    assert rep["rc"] == -9, (rep, r.stderr[-2000:])
    assert rep["seen"] and not rep["killed"], rep  # it had workers, they outlived it for a moment, and ended
    # the workers went at once, not after their scene; Ray's folder watcher, which killed them, may then take
    # its time to remove the cluster's folder (seconds on a loaded machine), and ends by itself
    workers = [s for cmd, s in rep["gone"] if "-m datagen.stopping" not in cmd]
    assert all(s < 1.0 for s in workers), rep
    r, rep = launched(tmp_path, [*args, "--resume"], env=run_env(short_tmp))
    assert rep["rc"] == 0 and not rep["killed"], (rep, r.stderr[-2000:])
    assert_same_dataset(tiny_dataset, out)
    no_leftovers(out, short_tmp)


def test_resume_refuses_another_seed_samples_or_config_and_reuses_its_own(tiny_dataset, cache_dir, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(tiny_dataset, out)
    shutil.rmtree(out / "test")  # one scene left to do
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    for args, line in [(["--config", CONFIG, "--seed", "2"], "seed: 0 in"),
                       (["--config", CONFIG, "render.samples=5"], "render.samples: 2 in"),
                       (["--config", REPO / "configs" / "default.yaml"], "name: \"test\" in")]:
        r = datagen("generate", "--out", out, "--resume", "--no-progress", "--cache-dir", cache_dir, *args)
        assert r.returncode == 2, r.stderr[-2000:]
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {line}"), lines
        assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before  # nothing written
    # keys that change no file may differ; no --config reuses the recorded one
    r = datagen("generate", "--out", out, "--resume", "--no-progress", "--cache-dir", cache_dir, "render.threads=1",
                "--workers", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    assert_same_dataset(tiny_dataset, out)


def test_validate_flags_a_hand_mixed_dataset(tiny_dataset, tmp_path):
    out = tmp_path / "mixed"
    shutil.copytree(tiny_dataset, out)
    r = datagen("validate", out, "--no-progress")
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout[-2000:]
    scene = out / "test" / "000000" / "scene.json"
    spec = json.loads(scene.read_text())
    spec["render"]["samples"] = 5  # as a resume with render.samples=5 would have written it
    scene.write_text(json.dumps(spec))
    other = out / "trainval" / "000001" / "scene.json"
    spec = json.loads(other.read_text())
    spec["seed"], spec["cameras"][0]["seed"] = 2, 12345  # and a scene of another --seed
    other.write_text(json.dumps(spec))
    r = datagen("validate", out, "--no-progress")
    assert r.returncode == 1, r.stdout[-2000:]
    assert "render.samples is 5, the dataset's config says 2" in r.stdout, r.stdout[-2000:]
    assert "scene seed 2 differs from the dataset's seed 0" in r.stdout, r.stdout[-2000:]
    # a dataset written before dataset.json had a config hash: the same findings, as warnings
    meta = json.loads((out / "dataset.json").read_text())
    del meta["config_hash"]
    (out / "dataset.json").write_text(json.dumps(meta))
    r = datagen("validate", out, "--no-progress")
    assert r.returncode == 0 and "warning:" in r.stdout and "render.samples is 5" in r.stdout, r.stdout[-2000:]


def test_merge_refuses_a_duplicate_or_missing_shard_and_partial_records_it(cache_dir, tmp_path):
    shards = [tmp_path / f"s{i}" for i in range(2)]
    r = datagen("generate", "--config", CONFIG, "--out", shards[0], "--no-progress", "--cache-dir", cache_dir,
                "--shard", "0/2")
    assert r.returncode == 0, r.stderr[-3000:]
    dup = tmp_path / "s0-copy"
    shutil.copytree(shards[0], dup)
    r = datagen("merge", tmp_path / "m1", shards[0], dup)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: shard 0/2 given 2 times ({shards[0]}, {dup}); each shard once"], r.stderr
    r = datagen("merge", tmp_path / "m2", shards[0], shards[0])
    assert r.returncode == 2 and "shard 0/2 given 2 times" in r.stderr, r.stderr
    r = datagen("merge", tmp_path / "m3", shards[0])
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: shard 1/2 missing (given: 0/2); pass --partial to merge what is there"], r.stderr
    assert not (tmp_path / "m1").exists() and not (tmp_path / "m3").exists()
    r = datagen("merge", tmp_path / "m4", shards[0], "--partial")
    assert r.returncode == 0, r.stderr[-2000:]
    meta = json.loads((tmp_path / "m4" / "dataset.json").read_text())
    assert meta["complete"] is False and meta["partial_merge"] == {"shards": 2, "merged": [0], "missing": [1],
                                                                  "unfinished": []}
    r = datagen("validate", tmp_path / "m4", "--no-progress")
    assert "did not finish (complete: false)" in r.stdout, r.stdout[-2000:]
    merge_resumes_and_keeps_its_inputs(tmp_path / "m4", shards[0], dup)


def merge_resumes_and_keeps_its_inputs(merged: Path, shard: Path, other_shard: Path):
    """An interrupted merge (a scene half-copied under its temporary name) goes on to the same
    files; a shard, a shard's folder or another config's dataset as the output is refused."""
    before = sorted(p.relative_to(merged).as_posix() for p in merged.rglob("*") if p.is_file())
    scene = next((merged / "trainval").iterdir())
    half = scene.parent / f".tmp-{scene.name}-99999"
    scene.rename(half)
    rgb = next(half.glob("*/rgb.png"))
    rgb.unlink()  # a hard link to the shard's file: not written through
    rgb.write_bytes(b"half")
    r = datagen("merge", merged, shard, "--partial")
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(p.relative_to(merged).as_posix() for p in merged.rglob("*") if p.is_file()) == before
    r = datagen("merge", shard, shard, "--partial")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: {shard}: one of the shards; merge into a folder of its own"], r.stderr
    r = datagen("merge", other_shard, shard, "--partial")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: {other_shard}: a shard's folder (0/2); merge into a folder of its own"], r.stderr
    meta = json.loads((merged / "dataset.json").read_text())
    meta["config"]["seed"] = 7
    (merged / "dataset.json").write_text(json.dumps(meta))
    r = datagen("merge", merged, shard, "--partial")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: {merged}: holds a dataset of another config (seed); merge into a folder of its own"], r.stderr


def test_build_shapes_stops_its_pool_on_sigterm(tmp_path, short_tmp):
    cache = tmp_path / "cache"
    args = ["--config", CONFIG, "--workers", "2", "--limit", "6", "--cache-dir", cache]
    # once the first shape entry is in the cache, the two workers are busy with the next ones
    r, rep = launched(tmp_path, args, env=run_env(short_tmp), command=("datagen", "assets", "build-shapes"),
                      signal_after=("TERM", str(cache / "shapes" / "*" / "*" / "info.json")))
    assert rep["rc"] == 143 and not rep["killed"], (rep, r.stderr[-2000:])
    assert r.stderr.strip().splitlines()[-1].startswith("stopped by SIGTERM: the shapes built so far are kept")
    assert not list(short_tmp.iterdir()), list(short_tmp.iterdir())
    r, rep = launched(tmp_path, args, env=run_env(short_tmp), command=("datagen", "assets", "build-shapes"))
    assert rep["rc"] == 0 and "shapes for 6 assets" in r.stdout, r.stderr[-2000:]


def test_refmodel_train_writes_its_checkpoint_on_sigterm_and_resumes(tiny_dataset, tmp_path, short_tmp):
    import torch

    run = tmp_path / "run"
    args = ["train", "--config", REPO / "configs" / "model" / "cpu-tiny.yaml", "--data", tiny_dataset, "--out", run,
            "--no-progress", "train.max_steps=4", "train.checkpoint_every=100", "data.workers=1"]
    r, rep = launched(tmp_path, args, env=run_env(short_tmp), command=("refmodel",),
                      signal_after=("TERM", str(run / "log.jsonl")))
    assert rep["rc"] == 143 and not rep["killed"], (rep, r.stderr[-2000:])
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("stopped by SIGTERM at step ") and "--resume" in last, last
    step = torch.load(run / "checkpoint.pt", weights_only=True)["step"]
    assert 1 <= step < 4
    r, rep = launched(tmp_path, [*args, "--resume"], env=run_env(short_tmp), command=("refmodel",))
    assert rep["rc"] == 0, r.stderr[-2000:]
    assert torch.load(run / "checkpoint.pt", weights_only=True)["step"] == 4


def test_a_resumed_training_logs_each_step_once_and_a_fresh_one_refuses_a_run_folder(tiny_dataset, tmp_path):
    """A run killed after its checkpoint had logged steps past it, which the resumed run logged
    again; a training without --resume into a run's folder went on with its log and replaced its
    checkpoint."""
    import torch

    run = tmp_path / "run"
    args = ["train", "--config", REPO / "configs" / "model" / "cpu-tiny.yaml", "--data", tiny_dataset, "--out", run,
            "--no-progress", "train.max_steps=4", "train.log_every=1", "data.workers=0"]
    r = refmodel_cli(*args, "train.pause_at=2")
    assert r.returncode == 0, r.stderr[-2000:]
    log = run / "log.jsonl"
    rows = log.read_text().splitlines()
    assert [json.loads(x)["step"] for x in rows] == [1, 2]
    log.write_text("".join(f"{x}\n" for x in rows) + rows[-1].replace('"step": 2', '"step": 3') + "\n{\"step\": 4, \"to")
    r = refmodel_cli(*args)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: --out {run}: holds a run (checkpoint.pt); --resume goes on from it, or train into another --out"]
    assert torch.load(run / "checkpoint.pt", weights_only=True)["step"] == 2
    r = refmodel_cli(*args, "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == [1, 2, 3, 4]


def refmodel_cli(*args):
    return subprocess.run([sys.executable, "-m", "refmodel", *map(str, args)], cwd=REPO, capture_output=True, text=True)


def test_a_second_training_into_the_same_folder_stops_at_once_and_leaves_the_first_whole(tiny_dataset, tmp_path):
    """Two ``refmodel train`` into one --out (a command run twice, two fitness drivers) would mix
    their checkpoints and log rows: the second stops with one line naming the first."""
    import signal
    import time

    import torch

    run = tmp_path / "run"
    args = [sys.executable, "-m", "refmodel", "train", "--config", REPO / "configs" / "model" / "cpu-tiny.yaml",
            "--data", tiny_dataset, "--out", run, "--no-progress", "train.max_steps=500", "train.log_every=1",
            "data.workers=0"]
    first = subprocess.Popen(args, cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        while not (run / "log.jsonl").exists() and first.poll() is None:
            time.sleep(0.05)
        second = subprocess.run([*args, "--resume"], cwd=REPO, capture_output=True, text=True)
        assert second.returncode == 2, second.stderr[-2000:]
        assert second.stderr.strip() == (f"error: {run} is being written by another refmodel training (pid {first.pid}); "
                                         "wait for it to end or choose another --out"), second.stderr[-2000:]
        assert first.poll() is None
    finally:
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=120)
    assert first.returncode == 143, err[-2000:]
    steps = [json.loads(x)["step"] for x in (run / "log.jsonl").read_text().splitlines()]
    assert steps == list(range(1, len(steps) + 1))  # one run's rows, none of the second's
    assert torch.load(run / "checkpoint.pt", weights_only=True)["step"] == steps[-1]
    assert not (run / ".refmodel.lock").exists()
    # the lock went with the first: the same command goes on from its checkpoint
    again = subprocess.run([*args[:-3], "train.max_steps=" + str(steps[-1] + 1), "train.log_every=1",
                            "data.workers=0", "--resume"], cwd=REPO, capture_output=True, text=True)
    assert again.returncode == 0, again.stderr[-2000:]
    assert torch.load(run / "checkpoint.pt", weights_only=True)["step"] == steps[-1] + 1


def test_a_stop_signal_in_a_deferred_block_is_raised_at_its_end_and_not_before():
    import os
    import signal

    from datagen.stopping import Stopped, deferred, stop_on_signals

    before = signal.getsignal(signal.SIGTERM)
    reached = []
    with pytest.raises(Stopped) as e:
        with stop_on_signals():
            with deferred():
                os.kill(os.getpid(), signal.SIGTERM)
                with deferred():  # a block inside another adds nothing: the outer one raises
                    reached.append("inner")
                reached.append("after the signal")
            reached.append("after the block")
    assert reached == ["inner", "after the signal"] and e.value.name == "SIGTERM" and e.value.exit_code == 143
    assert signal.getsignal(signal.SIGTERM) is before
    with deferred():  # outside stop_on_signals: nothing to defer
        assert signal.getsignal(signal.SIGTERM) is before


def test_a_stop_signal_ignored_on_entry_stays_ignored():
    """``nohup``'s SIGHUP, or a fitness lane's SIGINT (its driver stops it with SIGTERM): neither the
    driver's stop handler nor the trainer's takes over a signal ignored when it is installed."""
    import os
    import signal

    from datagen.stopping import Stopped, stop_on_signals
    from refmodel.train import stop_requests

    before = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        with stop_requests() as asked:
            os.kill(os.getpid(), signal.SIGHUP)
            assert asked == []
            os.kill(os.getpid(), signal.SIGTERM)
            assert asked == [signal.SIGTERM]
        with pytest.raises(Stopped) as e:
            with stop_on_signals():
                os.kill(os.getpid(), signal.SIGHUP)
                os.kill(os.getpid(), signal.SIGTERM)
        assert e.value.name == "SIGTERM" and signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, before)


def test_a_stop_signal_while_the_last_checkpoint_is_written_still_stops_the_training(tiny_dataset, tmp_path):
    """A signal after the loop's last look for one (the last checkpoint's writing) is not lost: the
    run is whole, and training says it stopped. A fitness lane whose training took its driver's
    SIGTERM there went on to score that model. The moment is picked by a profile hook on
    ``save_checkpoint``'s return, as launch.py picks one by a file's appearing."""
    import os
    import signal

    import torch

    from refmodel.config import load_ref_config
    from refmodel.train import TrainingStopped, train

    cfg = load_ref_config(REPO / "configs" / "model" / "cpu-tiny.yaml",
                          ["train.max_steps=1", "train.frames=2", "data.workers=0"])
    before, sent = signal.getsignal(signal.SIGTERM), []

    def at_return(frame, event, arg):
        if event == "return" and frame.f_code.co_name == "save_checkpoint" and not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)

    sys.setprofile(at_return)
    try:
        with pytest.raises(TrainingStopped) as e:
            train(cfg, tiny_dataset, tmp_path / "run", progress=False)
    finally:
        sys.setprofile(None)
    assert sent and e.value.step == 1 and e.value.exit_code == 143
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)["step"] == 1
    assert signal.getsignal(signal.SIGTERM) is before


def test_ctrl_c_in_a_benchmark_is_one_line_not_a_traceback(tmp_path):
    """SIGINT (Ctrl-C) while ``python -m benchmarks model`` measures: one line, exit 130, nothing left running."""
    args = ["model", "--configs", "cpu-tiny", "--batches", "1", "--steps", "100000", "--profile", "",
            "--data", tmp_path / "no-dataset"]
    r, rep = launched(tmp_path, args, command=("benchmarks",), signal_after=("INT", "12"))
    assert rep["rc"] == 130 and not rep["killed"] and not rep["seen"], (rep, r.stderr[-2000:])
    assert r.stderr.strip() == "benchmarks: stopped by SIGINT before its figures; run it again", r.stderr[-2000:]


def test_ctrl_c_in_a_generator_benchmark_is_one_line_and_leaves_no_temp_folder(cache_dir, tmp_path, short_tmp):
    """SIGINT while ``benchmarks scale`` starts Blender (inside datagen's generate, whose handler turns
    it into ``Stopped``): one line, exit 130, nothing left in TMPDIR (its scratch datasets and
    Blender's folders; scripts/gpu_check.sh stops its stages so at their time limits)."""
    args = ["scale", "--scale-executors", "local", "--scale-workers", "1", "--tiny", "--cache", cache_dir,
            "--set", "render.device=cpu"]
    r, rep = launched(tmp_path, args, env=run_env(short_tmp), command=("benchmarks",),
                      signal_after=("INT", str(short_tmp / "datagen-blender-*" / "blender_*")))
    assert rep["rc"] == 130 and not rep["killed"], (rep, r.stderr[-2000:])
    assert r.stderr.strip().splitlines()[-1] == "benchmarks: stopped by SIGINT before its figures; run it again", \
        r.stderr[-2000:]
    no_leftovers(tmp_path, short_tmp)


@needs_fixtures
def test_ctrl_c_in_the_fixture_check_is_one_line_and_leaves_nothing_running(tmp_path):
    """SIGINT (Ctrl-C) once ``scripts/check_fixtures.py`` has written its first scene: generate takes it,
    and the check ends in one line naming where its frames are, exit 130, every process gone."""
    out = tmp_path / "check"
    report = tmp_path / "launch.json"
    cmd = [sys.executable, LAUNCH, str(report), "15", "--signal", "INT", "--after", str(out / "dataset" / "trainval" / "*"),
           "--", sys.executable, str(REPO / "scripts" / "check_fixtures.py"), "--out", str(out), "--frames", "1",
           "--size", "64x36", "--no-progress"]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    rep = json.loads(report.read_text())
    assert rep["rc"] == 130 and not rep["killed"], (rep, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and r.stderr.strip().splitlines()[-1] == (
        f"check_fixtures: stopped by SIGINT; run it again to check (its frames so far are in {out})"), r.stderr[-2000:]


def test_ctrl_c_in_refmodel_predict_is_one_line_and_the_same_command_then_predicts_every_frame(tiny_dataset,
                                                                                                 tmp_path):
    """SIGINT (Ctrl-C) while ``refmodel predict`` works through a split's frames: one line, exit 130,
    no traceback; eval refuses the partial folder, and the same command then predicts it whole."""
    ckpt, pred = tmp_path / "run", tmp_path / "pred"
    r = subprocess.run([sys.executable, "-m", "refmodel", "train", "--config", REPO / "configs" / "model" / "cpu-tiny.yaml",
                        "--data", tiny_dataset, "--out", ckpt, "--no-progress", "train.max_steps=1", "data.workers=0"],
                       cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    args = ["predict", "--checkpoint", ckpt / "checkpoint.pt", "--data", tiny_dataset, "--split", "trainval",
            "--mask", "gt", "--out", pred, "--no-progress"]
    r, rep = launched(tmp_path, args, command=("refmodel",), signal_after=("INT", str(pred / "trainval" / "*" / "*")))
    assert rep["rc"] == 130 and not rep["killed"], (rep, r.stderr[-2000:])
    assert r.stderr.strip() == "stopped by SIGINT before it finished; run the same command again", r.stderr[-2000:]
    evaluate = [sys.executable, "-m", "refmodel", "eval", "--data", tiny_dataset, "--pred", pred, "--split", "trainval",
                "--out", tmp_path / "eval"]
    r = subprocess.run(evaluate, cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and "is missing (predict every frame of the split)" in r.stderr, r.stderr[-2000:]
    r, rep = launched(tmp_path, args, command=("refmodel",))
    assert rep["rc"] == 0, r.stderr[-2000:]
    r = subprocess.run(evaluate, cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
