"""Consumer fitness: does a model trained on generated frames work on unseen models, and do more frames help?

    .venv/bin/python scripts/fitness.py [--work runs/fitness] [--report docs]     # make fitness
    .venv/bin/python scripts/fitness.py --tiny --work /tmp/fit --report /tmp/fit/report   # the smoke run

With the project's own commands, called in this process (their ``main``, as the command line
does, without a Python start per step), each step's output in WORK/logs/:
1. ``datagen generate --config configs/fitness.yaml``: trainval frames and a test split of
   models, textures and HDR maps trainval never uses;
2. for each training size (the 1x / 4x / 16x prefixes of trainval: 30 / 120 / 480 frames),
   ``refmodel train-seg`` and ``refmodel train`` with configs/model/cpu-small.yaml and the same
   step budget, plus a second seed for the largest (``--seeds N``: N seeds of every size); an
   untrained model beside them;
3. ``refmodel predict`` + ``refmodel eval`` of every model on the test split with the
   predicted mask ("Ours"), on 10 of its own training frames and on 10 of val.txt's (seen models,
   unseen views); the largest size's and the untrained model also without their mask (an extra),
   and the largest size's Ours-BG (trained and tested without a mask, ``n480-bg``) beside them;
   with ``--snapshots 6000,12000``, also the checkpoints those steps of its schedule kept
   (``train.snapshots``) on the test split: a learning curve, with its own plot;
   with ``--sensor`` (frames generated with the sensor's depth too), the largest size also on the
   test split read with it, and ``n480-sensor``, trained and scored on it;
4. WORK/fitness.json, REPORT/FITNESS.md's tables and the claim's verdict (test part mAP@50
   rises with the frames, each step more than the seeds' spread), REPORT/images/fitness.png
   (test part mAP@50 and shape mAP against the number of training frames) and the predictions
   of four test frames of the largest run (REPORT/images/fitness-predictions.jpg).

Every step writes its outputs atomically or is resumable, and is skipped when they are there:
stop it at any moment and run it again to go on. One progress bar over all steps.

This file is the driver (the command line, the order of the steps); fitness_plan.py holds the
plan and the bookkeeping, fitness_lanes.py the training, fitness_scoring.py the scores,
fitness_report.py the report.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fitness_lanes import generate_and_train, status, train_lane
from fitness_plan import (DATA, DAY_BUDGET_HOURS, MODEL, REPO, SCORES, Job, Plan, Run, Steps, complete,
                          estimate_hours, sensor_missing)
from fitness_report import write_report
from fitness_scoring import score_masks, score_run, scores_so_far


def parse(argv) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", default=str(REPO / "runs" / "fitness"))
    p.add_argument("--report", default=str(REPO / "docs"), help="FITNESS.md and images/ go here")
    p.add_argument("--data", help="the generated frames (default WORK/data): another run's, to train the same "
                                  "frames with another --steps")
    p.add_argument("--own-frames", type=int, help="how many of its own training frames each model is scored on "
                                                  "(default 10; as many of val.txt's)")
    p.add_argument("--steps", type=int, help="the detector's step budget (default: the model config's train.max_steps); "
                                             "with --segment-only, the segmentation model's (segment.train.max_steps)")
    p.add_argument("--seeds", type=int, default=1,
                   help="seeds of every size (default 1: one, and a second for the largest); the claim's spread is "
                        "the widest of a size's seeds")
    p.add_argument("--snapshots", default="",
                   help="detector steps, comma-separated (6000,12000), whose checkpoints are kept and scored on the "
                        "test split too: a learning curve of the run's schedule")
    p.add_argument("--tiny", action="store_true", help="a few frames and steps: the test suite's smoke run")
    p.add_argument("--lanes", type=int, default=2,
                   help="training runs at once, one thread each (two on 2 cores: torch's small ops gain little "
                        "from a second thread)")
    p.add_argument("--only", help=argparse.SUPPRESS)  # a lane: these runs' training and scores, nothing else
    p.add_argument("--segment-only", action="store_true",
                   help="train and score the foreground segmentation models only, every size and seed: the test "
                        "split's mask IoU against the number of frames (predict --oracle: the parts are the ground "
                        "truth's, the mask the model's), minutes where the detectors take hours")
    p.add_argument("--no-bg", action="store_true",
                   help="score the test split with the predicted mask only (Ours-BG shows – where not scored): "
                        "a weak model predicts parts all over the room without a mask, 3 to 5 times slower to score")
    p.add_argument("--extra-bg", action="store_true",
                   help="also score the largest masked model on the test split without its mask (an extra beside "
                        "Ours-BG, which is trained without one)")
    p.add_argument("--no-real", action="store_true",
                   help="leave out the real-model split (the PartNet-Mobility fixtures of ../shared rendered with the "
                        "fitness config's camera and lighting; absent without ../shared)")
    p.add_argument("--sensor", action="store_true",
                   help="the frames also get the sensor's depth (sensor.kind=stereo, docs/SENSOR.md): the largest size "
                        "is also scored on the test split read with it (trained on exact depth: the gap), and one more "
                        "model of that size is trained and scored on it (n480-sensor); --data of a run without it "
                        "needs a dataset generated with it")
    p.add_argument("--report-only", action="store_true",
                   help="write the report from the scores there are (a run stopped or under way): no step is run")
    p.add_argument("--status", action="store_true",
                   help="print where the run of these options stands (each detector's steps, pace, loss and scores; "
                        "each lane's training time left) from its files, and exit: no step is run")
    p.add_argument("--budget-hours", type=float, default=DAY_BUDGET_HOURS,
                   help=f"refuse a plan estimated to take longer (default {DAY_BUDGET_HOURS} h: a run begins and ends "
                        "in one working day)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    for name in ("steps", "seeds", "own_frames", "lanes"):
        value = getattr(a, name)
        if value is not None and value < 1:
            refuse(f"--{name.replace('_', '-')} {value}: must be at least 1")
    try:
        a.snapshots = tuple(sorted({int(x) for x in a.snapshots.split(",") if x.strip()}))
    except ValueError:
        refuse(f"--snapshots {a.snapshots}: must be steps, comma-separated (6000,12000)")
    if any(k < 1 for k in a.snapshots):
        refuse(f"--snapshots {','.join(map(str, a.snapshots))}: steps must be at least 1")
    if a.segment_only and (a.snapshots or a.no_bg or a.sensor):
        refuse("--snapshots, --no-bg and --sensor are the detector's; --segment-only trains none")
    for option, folder in (("--work", a.work), ("--report", a.report), ("--data", a.data)):
        if folder and Path(folder).exists() and not Path(folder).is_dir():  # a traceback once a step wrote there
            refuse(f"{option} {folder}: a file is where a folder must be")
    return a


def refuse(message: str):
    """An input the run cannot use: one line, exit 2, before anything is written."""
    print(f"fitness: {message}", file=sys.stderr)
    raise SystemExit(2)


def plan_of(a: argparse.Namespace) -> Plan:
    """The sizes, budgets and overrides the command line asks for."""
    plan = Plan.tiny() if a.tiny else Plan.full()
    plan.bg = not a.no_bg
    plan.extra_bg = a.extra_bg and not a.no_bg
    plan.real = plan.real and not a.no_real
    if a.sensor and not a.segment_only:
        plan.sensor = True
        plan.data_overrides += plan.sensor_data
    if a.own_frames is not None:
        plan.train_frames = a.own_frames
    if a.steps is not None:
        plan.steps = a.steps
        plan.model_overrides.append(f"{'segment.' if a.segment_only else ''}train.max_steps={a.steps}")
    plan.seeds = a.seeds
    plan.segment_only = a.segment_only
    if a.snapshots:
        plan.snapshots = a.snapshots
        plan.model_overrides.append(f"train.snapshots=[{','.join(map(str, a.snapshots))}]")
    return plan


def main(argv=None) -> int:
    a = parse(argv)
    plan = plan_of(a)
    work = Path(a.work)
    data = Path(a.data) if a.data else work / "data"
    runs = plan.runs()
    if plan.snapshots:
        from refmodel.config import load_ref_config

        budget = load_ref_config(MODEL, plan.model_overrides).train.max_steps
        if max(plan.snapshots) >= budget:
            refuse(f"--snapshots {','.join(map(str, plan.snapshots))}: steps must be below the detector's budget "
                   f"({budget} steps), whose last checkpoint is scored anyway")
    if plan.sensor and sensor_missing(data):
        refuse(f"--sensor: {data / 'dataset.json'} has no sensor depth (config sensor.kind is none): --data a "
               f"dataset generated with {' '.join(plan.sensor_data)}, or a new --work")
    if not (a.status or a.report_only or a.only):
        over_budget(a, plan, data)
    if a.status:
        import time

        print("\n".join(status(plan, work, a.lanes, time.time())))
        return 0
    if a.report_only:
        for f in write_report(scores_so_far(plan, work, runs), work, Path(a.report), plan):
            print(f"wrote {f}")
        return 0
    from datagen.fileio import OutputLock, OutputLocked
    from datagen.stopping import Stopped, as_worker, stop_on_signals

    try:
        if a.only:
            as_worker()  # gone with the driver, even a SIGKILLed one; its SIGINT and SIGHUP are the driver's
            mine = [r for r in runs if r.name in a.only.split(",")]
            with stop_on_signals():  # the driver's SIGTERM, whichever step it finds (a training takes it itself)
                train_lane(Job(plan, work, data, Steps(work, 0, False)), mine)
            return 0
        # the lock: a second driver would train into the same folders
        with OutputLock(work, "fitness run", ".fitness.lock", "--work"), stop_on_signals():
            if plan.segment_only:
                total = 1 + 3 * len(runs) + 3
                return run_segment(a, Job(plan, work, data, Steps(work, total, not a.no_progress)))
            total = 1 + (len(SCORES) + len(plan.snapshots)) * len(runs) + 1 + len(SCORES) + 1
            return run_all(a, Job(plan, work, data, Steps(work, total, not a.no_progress)))
    except OutputLocked as e:
        refuse(str(e))
    except Stopped as e:  # the lanes are stopped (in_lanes), each step keeps what it had done
        print(f"fitness: {f'lane {a.only}' if a.only else 'run'} stopped by {e.name}; run the same command to go on",
              file=sys.stderr)
        return e.exit_code


def over_budget(a: argparse.Namespace, plan: Plan, data: Path) -> None:
    """Refuses, before anything starts, a plan whose estimate (``estimate_hours``) is over its day's
    budget (--budget-hours): nothing in runs/ survives to the next day here."""
    from datagen.config import load_config
    from refmodel.config import load_ref_config

    cfg = load_ref_config(MODEL, plan.model_overrides)
    frames = 0
    if not complete(data):
        dc = load_config(DATA, plan.data_overrides)
        frames = sum(s.scenes * dc.cameras_per_scene(name) for name, s in dc.splits.items())
    hours = estimate_hours(plan, cfg, a.lanes, frames)
    if hours["total"] > a.budget_hours:
        parts = ", ".join(f"{k} {v:.1f} h" for k, v in hours.items() if k != "total")
        refuse(f"this plan needs about {hours['total']:.1f} h on 2 cores ({parts}), over its budget of "
               f"{a.budget_hours:g} h: fewer --steps, --seeds or --own-frames, --no-bg, or --budget-hours H")


def run_all(a: argparse.Namespace, job: Job) -> int:
    """Every step in order, each skipped where its output is there: frames, training (in lanes),
    scores, the untrained model's, the pictures, the report."""
    plan, work, data, steps = job.plan, job.work, job.data, job.steps
    scores = generate_and_train(a, job)
    largest = job.run_dir(Run(plan.sizes[-1]).name)
    untrained = job.run_dir("untrained")
    steps.run("untrained", [["refmodel", "train", "--config", MODEL, "--data", data, "--out", untrained,
                             "--no-progress", *plan.model_overrides, "train.max_steps=1", "train.lr=1e-12",
                             "train.min_lr=1e-12"]], untrained / "checkpoint.pt")
    table = {"untrained": score_run(job, None, largest / "seg" / "checkpoint.pt"), **scores}
    vis = work / "pred" / "vis"
    steps.run("vis", [["refmodel", "predict", "--checkpoint", largest / "checkpoint.pt", "--seg-checkpoint",
                       largest / "seg" / "checkpoint.pt", "--data", data, "--split", "test", "--frames",
                       plan.vis_frames, "--vis", "--out", vis, "--no-progress", *plan.predict_overrides]],
              vis / "done")
    (vis / "done").touch()
    steps.close()
    (work / "fitness.json").write_text(json.dumps(table, indent=1))
    written = write_report(table, work, Path(a.report), plan)
    for f in written:
        print(f"wrote {f}")
    return 0


def run_segment(a: argparse.Namespace, job: Job) -> int:
    """--segment-only: the frames, every run's segmentation model and its mask scores, an untrained
    one's, the report."""
    scores = generate_and_train(a, job)
    untrained = job.run_dir("untrained") / "seg"
    job.steps.run("untrained-seg", [["refmodel", "train-seg", "--config", MODEL, "--data", job.data, "--out", untrained,
                                     "--no-progress", *job.plan.model_overrides, "segment.train.max_steps=1",
                                     "segment.train.lr=1e-12", "segment.train.min_lr=1e-12"]],
                  untrained / "checkpoint.pt")
    table = {"untrained": {"frames": 0, **score_masks(job, "untrained", 0, untrained / "checkpoint.pt")}, **scores}
    job.steps.close()
    (job.work / "fitness-segment.json").write_text(json.dumps(table, indent=1))
    for f in write_report(table, job.work, Path(a.report), job.plan):
        print(f"wrote {f}")
    return 0


def quiet_on_closed_pipe(run) -> int:
    """``fitness.py --status | head``: a reader that closed the pipe ends the output, not a traceback."""
    import os

    try:
        rc = run()
        sys.stdout.flush()
        return rc
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the interpreter's own flush at exit
        return 0


if __name__ == "__main__":
    sys.exit(quiet_on_closed_pipe(main))
