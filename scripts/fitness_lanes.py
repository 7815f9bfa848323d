"""The fitness run's training: the frames, then every run's segmentation model and detector, in
lanes (child processes of one thread each), and where a run stands from its files (``--status``).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from fitness_plan import (DATA, MODEL, Job, Plan, Run, common_args, complete, finished, headline, kept_rows,
                          lanes_of, metrics_path, pct, score_labels, training_stats, value_at, write_train_list)
from fitness_real import generate_real
from fitness_scoring import score_masks, score_run, score_snapshot

DRIVER = Path(__file__).with_name("fitness.py")

def generate_and_train(a: argparse.Namespace, job: Job) -> dict[str, dict]:
    """The frames, then every run trained and scored (in lanes): the table's trained rows."""
    data = job.data
    job.steps.run("generate", [["datagen", "generate", "--config", DATA, "--out", data, "--resume", "--no-progress",
                                *job.plan.data_overrides]], data / "dataset.json" if complete(data) else None)
    write_train_list(data, job.train_list)
    generate_real(job)
    if a.lanes > 1:
        in_lanes(a, job.plan.runs(), job)
    return train_lane(job, job.plan.runs())


def train_lane(job: Job, runs: list[Run]) -> dict[str, dict]:
    """Runs trained and scored in turn. With --snapshots, the learning curve first: every run is
    trained to the first snapshot's step (``train.pause_at``, the schedule still the budget's) and
    that snapshot scored, then every run to the next, and so on; then each run to its budget and
    its scores. So all sizes' points at a snapshot come before any model's end. With
    --segment-only, each run's segmentation model and its mask scores."""
    if job.plan.segment_only:
        return {run.name: segment_and_score(job, run) for run in runs}
    for k in job.plan.snapshots:
        for run in runs:
            train_to(job, run, pause_at=k)
            if not (run.bg or run.sensor):  # the curve is of the masked models on the exact depth
                score_snapshot(job, run.name, k, job.run_dir(run.name) / "seg" / "checkpoint.pt", counted=False)
    return {run.name: train_and_score(job, run) for run in runs}


def train_to(job: Job, run: Run, pause_at: int | None = None) -> None:
    """A run's segmentation model, then its detector to step ``pause_at`` (None: its whole budget;
    a detector past that step already is left as it is)."""
    from refmodel.config import load_ref_config

    name, n, out = run.name, run.n, job.run_dir(run.name)
    cfg = load_ref_config(MODEL, job.plan.model_overrides)
    counted = pause_at is None
    if not run.bg:  # Ours-BG reads the whole cloud: no segmentation model
        train_seg(job, run, counted)
    extra = [f"train.pause_at={pause_at}"] if pause_at else []
    job.steps.run(f"train-{name}", [["refmodel", "train", *common_args(job, run), "--out", out, "--resume",
                                     f"train.frames={n}", *extra]],
                  out / "checkpoint.pt" if finished(out, pause_at or cfg.train.max_steps) else None, counted)


def train_seg(job: Job, run: Run, counted: bool = True) -> Path:
    """A run's segmentation model on its first ``n`` frames; its checkpoint."""
    from refmodel.config import load_ref_config

    out = job.run_dir(run.name) / "seg"
    cfg = load_ref_config(MODEL, job.plan.model_overrides)
    job.steps.run(f"train-seg-{run.name}", [["refmodel", "train-seg", *common_args(job, run), "--out", out, "--resume",
                                             f"segment.train.frames={run.n}"]],
                  out / "checkpoint.pt" if finished(out, cfg.segment.train.max_steps) else None, counted)
    return out / "checkpoint.pt"


def segment_and_score(job: Job, run: Run) -> dict:
    """--segment-only: a run's segmentation model and its masks' scores."""
    seg = train_seg(job, run)
    return {"frames": run.n, **score_masks(job, run.name, run.n, seg), **training_stats(seg.parent)}


def train_and_score(job: Job, run: Run) -> dict:
    """One training size: its segmentation model, its detector, then its scores (with --snapshots,
    the test split's at each snapshot too)."""
    train_to(job, run)
    out = job.run_dir(run.name)
    row = score_run(job, run, out / "seg" / "checkpoint.pt")
    return {**row, **training_stats(out)}


def in_lanes(a, runs: list[Run], job: Job) -> None:
    """The training runs in ``a.lanes`` child processes of one thread each, dealt by ``lanes_of``.

    A child that fails stops the others; a signal to this process stops them too (each takes its
    stop signal as ``refmodel train`` does), so a run stopped here resumes as a serial one would.
    """
    import os
    import subprocess
    import time

    from refmodel.config import load_ref_config

    steps, work = job.steps, job.work
    cfg = load_ref_config(MODEL, job.plan.model_overrides)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    lanes = [",".join(r.name for r in lane) for lane in lanes_of(job.plan, cfg, a.lanes)]
    base = [sys.executable, str(DRIVER), "--work", str(work), "--report", str(a.report), "--no-progress",
            *(["--no-bg"] if a.no_bg else []), *(["--extra-bg"] if a.extra_bg else []),
            *(["--no-real"] if a.no_real else []), *(["--tiny"] if a.tiny else []), *(["--sensor"] if a.sensor else []),
            *(["--segment-only"] if a.segment_only else []),
            *(["--data", a.data] if a.data else []), *(["--steps", str(a.steps)] if a.steps else []),
            *(["--own-frames", str(a.own_frames)] if a.own_frames else []), "--seeds", str(a.seeds),
            *(["--snapshots", ",".join(map(str, a.snapshots))] if a.snapshots else [])]
    children = [subprocess.Popen([*base, "--only", names], env=env) for names in lanes]
    if steps.bar:
        steps.bar.set_postfix_str(f"{len(lanes)} lanes: {' | '.join(lanes)}", refresh=True)
    try:
        while any(c.poll() is None for c in children):
            if any(c.returncode not in (None, 0) for c in children):
                break
            steps.at(1 + done_steps(cfg, job.plan, work, runs))
            time.sleep(2 if a.tiny else 15)
    finally:
        for c in children:
            if c.poll() is None:
                c.send_signal(signal.SIGTERM)
        for c in children:
            c.wait()
        steps.at(1)  # the steps below count them again, each skipped as done
    failed = [names for names, c in zip(lanes, children) if c.returncode != 0]
    if failed:
        raise SystemExit(f"fitness: the lane of {', '.join(failed)} failed; see {work / 'logs'}")


@dataclass
class Progress:
    """A detector's training so far, from its log.jsonl: the last step logged, and the median pace
    and mean loss of its last rows (None before the first row)."""

    step: int = 0
    seconds_per_step: float | None = None
    loss: float | None = None
    logged_at: float | None = None  # the log's modification time


def progress(run: Path, last: int = 20) -> Progress:
    log = run / "log.jsonl"
    if not log.exists():
        return Progress()
    rows = []
    for line in log.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # the line a lane is writing now
            continue
    rows = kept_rows([r for r in rows if isinstance(r, dict) and "step" in r])
    if not rows:
        return Progress(logged_at=log.stat().st_mtime)
    tail = rows[-last:]
    paces = sorted(1 / r["steps_per_s"] for r in tail if r.get("steps_per_s"))
    losses = [r["total"] for r in tail if "total" in r]
    return Progress(rows[-1]["step"], paces[len(paces) // 2] if paces else None,
                    sum(losses) / len(losses) if losses else None, log.stat().st_mtime)


def status(plan: Plan, work: Path, lanes: int, now: float) -> list[str]:
    """Where a run stands, from its files only (a run under way, stopped, or done): each detector's
    steps of the budget, pace, loss and scores, and each lane's training time left at its pace."""
    from refmodel.config import load_ref_config

    cfg = load_ref_config(MODEL, plan.model_overrides)
    budget, runs, dealt = plan.budget(cfg), plan.runs(), lanes_of(plan, cfg, lanes)
    state = {r.name: progress(plan.trained(work, r.name)) for r in runs}
    what, scored_as = ("segmentation models", "mask IoU") if plan.segment_only else ("detectors", "part mAP@50")
    lines = [f"fitness {work}: {len(runs)} {what} of {budget} steps in {min(lanes, len(runs))} lanes",
             f"{'model':<12} {'steps':>15} {'s/step':>7} {'loss':>6}  scored ({scored_as}, %)"]
    for name in ["untrained", *state]:
        p = state.get(name, Progress())
        trained = "–" if name == "untrained" else f"{p.step} / {budget}"
        pace = "–" if p.seconds_per_step is None else f"{p.seconds_per_step:.2f}"
        loss = "–" if p.loss is None else f"{p.loss:.1f}"
        scored = [f"{label} {pct(value_at(json.loads(metrics_path(work, name, label).read_text()), *headline(label)), 2)}"
                  for label in score_labels(plan) if metrics_path(work, name, label).exists()]
        lines.append(f"{name:<12} {trained:>15} {pace:>7} {loss:>6}  {', '.join(scored) or '–'}")
    known = [p.seconds_per_step for p in state.values() if p.seconds_per_step]
    paces = {}
    for i, lane in enumerate(dealt, 1):
        logged = [state[r.name].seconds_per_step for r in lane if state[r.name].seconds_per_step]
        pace = paces[i] = logged[-1] if logged else (sum(known) / len(known) if known else None)
        left = sum(max(0, budget - state[r.name].step) for r in lane)
        when = [state[r.name].logged_at for r in lane if state[r.name].logged_at]
        ago = f", last logged {(now - max(when)) / 60:.0f} min ago" if when else ""
        hours = f", about {left * pace / 3600:.1f} h at {pace:.2f} s a step, then its scores" if pace and left else ""
        lines.append(f"lane {i} ({', '.join(r.name for r in lane)}): {left} steps left{hours}{ago}")
    return lines + next_point(plan, runs, state, dealt, paces)


def next_point(plan: Plan, runs: list[Run], state: dict, dealt: list[list[Run]], paces: dict) -> list[str]:
    """The learning curve's next point (curve-first order: every model trains to a snapshot before
    any goes on): which snapshot, and each lane's steps and time to it."""
    ahead = [k for k in plan.snapshots if any(state[r.name].step < k for r in runs)]
    if not ahead:
        return []
    k, parts = ahead[0], []
    for i, lane in enumerate(dealt, 1):
        left = sum(max(0, k - state[r.name].step) for r in lane)
        if left:
            parts.append(f"lane {i} {left} steps" + (f" (about {left * paces[i] / 3600:.1f} h)" if paces[i] else ""))
    return [f"next point of the curve, every model at {k} steps: {', '.join(parts)}, then their scores"]


def done_steps(cfg, plan: Plan, work: Path, runs: list[Run]) -> int:
    """How many of the runs' steps are done (the progress bar of the lanes)."""
    count = 0
    for run in runs:
        out = work / "runs" / run.name
        count += 0 if run.bg else finished(out / "seg", cfg.segment.train.max_steps)
        count += 0 if plan.segment_only else finished(out, cfg.train.max_steps)
        count += sum(metrics_path(work, run.name, label).exists() for label in score_labels(plan))
    return count
