"""``python -m benchmarks learning``: wall time to a training loss, for two settings of one model
config trained side by side (one thread each, as the fitness lanes), on the same frames.

The baseline's loss at the end of its schedule (the mean of its last logged rows) is the target;
each run's time to it is the training wall time (from its log.jsonl) of the first logged row at
which the mean of the last ``--window`` rows is at or under it. Both runs' step times are measured
in the same minutes on the same machine, so the ratio holds even where the cores are busy; and,
free of what else ran, as the step it reached the target at times the seconds of one step of its
config, both configs' steps timed alternately in this process (one thread, synthetic batches).
``--runs`` reads two finished runs instead of training them.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# cpu-small's training before issue 44's item 6: its learning rate, one epoch of warm-up, 450 steps; the
# paper's zero queries (cpu-small starts them from the encoder's features since)
BEFORE = ("train.lr=9.0e-4 train.warmup_epochs=1 train.warmup_steps=null train.max_steps=450 "
          "model.query_init=zeros")


def final_loss(row: dict) -> float:
    """The loss of what inference reads, the last decoder layer's parts (refined and before the
    refiner): its ``layer<k>/`` terms. ``total`` sums every layer's, so it is not comparable between
    decoders of different depths; a log without per-layer terms gives its total."""
    layers = [int(k[5:].split("/")[0]) for k in row if k.startswith("layer") and "/" in k]
    if not layers:
        return row["total"]
    prefix = f"layer{max(layers)}/"
    return sum(v for k, v in row.items() if k.startswith(prefix))


def curve(log: Path) -> list[tuple[int, float, float]]:
    """(step, training wall seconds to it, the row's mean ``final_loss``) of a log.jsonl."""
    out, wall, last = [], 0.0, 0
    for line in log.read_text().splitlines():
        row = json.loads(line)
        wall += (row["step"] - last) / max(row["steps_per_s"], 1e-9)
        last = row["step"]
        out.append((row["step"], wall, final_loss(row)))
    return out


def smoothed(points: list[tuple[int, float, float]], window: int) -> list[tuple[int, float, float]]:
    """Each row's loss replaced by the mean over it and the ``window - 1`` rows before it."""
    return [(s, w, sum(p[2] for p in points[max(0, i + 1 - window): i + 1]) / min(window, i + 1))
            for i, (s, w, _) in enumerate(points)]


def time_to(points: list[tuple[int, float, float]], target: float) -> tuple[int, float] | None:
    """The first (step, wall seconds) whose smoothed loss is at or under ``target``; None if never."""
    return next(((s, w) for s, w, loss in points if loss <= target), None)


def train_both(a: argparse.Namespace, out: Path) -> dict[str, Path]:
    """Both settings trained at once, one thread each; their run folders."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    config = REPO / "configs" / "model" / f"{a.config}.yaml"
    runs = {"baseline": shlex.split(a.baseline), "candidate": shlex.split(a.candidate)}
    procs = {}
    try:
        for name, over in runs.items():
            cmd = [sys.executable, "-m", "refmodel", "train", "--config", str(config), "--data", a.data,
                   "--out", str(out / name), "--no-progress", f"train.split={a.split}", f"train.frames={a.frames}",
                   "train.log_every=%d" % a.log_every, *over]
            procs[name] = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for name, p in procs.items():
            err = p.communicate()[1]
            if p.returncode:
                raise SystemExit(f"benchmarks learning: the {name} run failed: {err.strip().splitlines()[-1:]}")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                p.wait()
    return {name: out / name for name in runs}


def alternating_seconds(configs: dict[str, Path], batch: int, rounds: int) -> dict[str, float]:
    """Seconds of one training step of each config, their steps taken in turn (so that both meet
    the same machine load), after one warm-up step each."""
    import time

    import torch

    from benchmarks.model import training_step
    from refmodel.config import load_ref_config

    torch.set_num_threads(1)
    steps = {k: training_step(load_ref_config(c), batch)[0] for k, c in configs.items()}
    for step in steps.values():
        step()
    spent = dict.fromkeys(steps, 0.0)
    for _ in range(rounds):
        for k, step in steps.items():
            t = time.perf_counter()
            step()
            spent[k] += time.perf_counter() - t
    return {k: v / rounds for k, v in spent.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks learning", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a dataset (the fitness frames: runs/fitness/data)")
    p.add_argument("--split", default="train", help="train, or a frame list (the fitness run's stratified order)")
    p.add_argument("--frames", type=int, default=120, help="train on the first N frames of the split")
    p.add_argument("--config", default="cpu-small")
    p.add_argument("--baseline", default=BEFORE, help="overrides of the baseline run (default: cpu-small before)")
    p.add_argument("--candidate", default="", help="overrides of the candidate run (default: the config as it is)")
    p.add_argument("--window", type=int, default=5, help="logged rows the loss is averaged over")
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--out", help="keep both runs here (default: a temporary folder)")
    p.add_argument("--runs", nargs=2, metavar=("BASELINE", "CANDIDATE"), help="two finished run folders to compare")
    p.add_argument("--rounds", type=int, default=4, help="alternating timed steps of each config")
    a = p.parse_args(argv)
    if not (REPO / "configs" / "model" / f"{a.config}.yaml").is_file():
        p.error(f"no model config {a.config!r} (configs/model/{a.config}.yaml)")
    from datagen.io import is_dataset

    if not is_dataset(a.data):
        p.error(f"--data {a.data}: no dataset.json there")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(a.out) if a.out else Path(tmp)
        dirs = dict(zip(("baseline", "candidate"), map(Path, a.runs))) if a.runs else train_both(a, out)
        runs = {k: smoothed(curve(d / "log.jsonl"), a.window) for k, d in dirs.items()}
        batch = min(load_batch(d) for d in dirs.values())
        seconds = alternating_seconds({k: d / "config.yaml" for k, d in dirs.items()}, batch, a.rounds)
    report(a, runs, seconds)
    return 0


def load_batch(run: Path) -> int:
    from refmodel.config import load_ref_config

    return load_ref_config(run / "config.yaml").train.batch


def report(a: argparse.Namespace, runs: dict, seconds: dict[str, float]) -> None:
    target = runs["baseline"][-1][2]
    print(f"[learning] {a.config} on {a.frames} frames of {a.data} ({a.split}); target: the baseline's final loss "
          f"{target:.2f} (its last decoder layer's terms, mean of its last {a.window} logged rows)")
    reached = {}
    for name, pts in runs.items():
        hit = time_to(pts, target)
        reached[name] = hit
        at = (f"reaches it at step {hit[0]}, {hit[1]:.0f} s of its log, {hit[0] * seconds[name]:.0f} s at "
              f"{seconds[name]:.3f} s a step timed alternately") if hit else "never reaches it"
        print(f"[learning] {name}: {pts[-1][0]} steps in {pts[-1][1]:.0f} s, final loss {pts[-1][2]:.2f}; {at}")
    if reached["candidate"]:
        b, c = reached["baseline"], reached["candidate"]
        print(f"[learning] wall time to the baseline's final loss, candidate / baseline: {c[1] / b[1]:.2f} by the "
              f"logs, {c[0] * seconds['candidate'] / (b[0] * seconds['baseline']):.2f} by steps x alternately "
              f"timed step ({seconds['candidate'] / seconds['baseline']:.2f} of the baseline's step)")
