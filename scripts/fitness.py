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
   predicted mask ("Ours") and with none ("Ours-BG"), and on 60 of its own training frames;
   with ``--snapshots 6000,12000``, also the checkpoints those steps of its schedule kept
   (``train.snapshots``) on the test split: a learning curve, with its own plot;
4. WORK/fitness.json, REPORT/FITNESS.md's tables and the claim's verdict (test part mAP@50
   rises with the frames, each step more than the seeds' spread), REPORT/images/fitness.png
   (test part mAP@50 and shape mAP against the number of training frames) and the predictions
   of four test frames of the largest run (REPORT/images/fitness-predictions.jpg).

Every step writes its outputs atomically or is resumable, and is skipped when they are there:
stop it at any moment and run it again to go on. One progress bar over all steps.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "configs" / "model" / "cpu-small.yaml"
DATA = REPO / "configs" / "fitness.yaml"
# the paper's Table 1 (SAPIEN models, 20,000 training frames, two A100s for days): a reference row, not this data
PAPER_TABLE1 = {"Ours": {"fscore@80": 0.7477, "cd@5": 0.7739, "iou@25": 0.4135},
                "Ours-BG": {"fscore@80": 0.7422, "cd@5": 0.7571, "iou@25": 0.4006}}


SCORES = ("test", "test_bg", "train")  # the test split with the predicted mask, with none, its own frames
SEG_SCORES = ("seg_test", "seg_train")  # --segment-only: the masks on the test split and on its own frames
TARGETS = {"part mAP@50": 0.30, "shape mAP CD@5%": 0.10}  # issue 29's, for the largest run (fractions, as metrics.json)


@dataclass(frozen=True)
class Run:
    """One detector to train: ``n`` training frames, a seed; seed 0 is named ``n<frames>``."""

    n: int
    seed: int = 0

    @property
    def name(self) -> str:
        return f"n{self.n}" + (f"-seed{self.seed}" if self.seed else "")


def score_labels(plan: "Plan") -> tuple[str, ...]:
    """A trained run's scores: ``SCORES``, then the test split at each snapshot (``test-6000``);
    with --segment-only, ``SEG_SCORES``."""
    if plan.segment_only:
        return SEG_SCORES
    return SCORES + tuple(Scoring.snapshot(k).label for k in plan.snapshots)


def headline(label: str) -> tuple[str, str]:
    """Where a score's headline figure lies in its metrics.json: part mAP@50, or a mask score's IoU."""
    return ("mask", "iou") if label in SEG_SCORES else ("part_map", "@50")


def metrics_path(work: Path, name: str, label: str) -> Path:
    """Where a run's score lies (its presence marks the step done)."""
    return work / "eval" / f"{name}-{label}" / "metrics.json"


@dataclass
class Plan:
    """Sizes, budgets and overrides of a run (full, or --tiny for the test suite)."""

    sizes: list[int]
    train_frames: int = 60  # own training frames scored
    data_overrides: list[str] = field(default_factory=list)
    model_overrides: list[str] = field(default_factory=list)
    predict_overrides: list[str] = field(default_factory=list)
    vis_frames: int = 4
    bg: bool = True  # also score the test split with no mask (Ours-BG)
    steps: int | None = None  # the detector's step budget where not the model config's
    seeds: int = 1  # seeds of every size; with 1, the largest still gets a second one
    snapshots: tuple[int, ...] = ()  # detector steps whose checkpoints are also scored on the test split
    segment_only: bool = False  # the segmentation models alone, their masks scored (no detector)

    def runs(self) -> list[Run]:
        """Every size's seeds, the sizes in order; the lanes deal them round-robin."""
        runs = [Run(n, s) for n in self.sizes for s in range(self.seeds)]
        return runs + [Run(self.sizes[-1], 1)] if self.seeds == 1 else runs

    @property
    def tag(self) -> str:
        """The report's names for this budget: "" for the config's, "-1500steps" for another."""
        return f"-{self.steps}steps" if self.steps else ""

    def trained(self, work: Path, name: str) -> Path:
        """The run folder of the model this plan trains last: the detector's, or the segmentation model's."""
        return work / "runs" / name / ("seg" if self.segment_only else "")

    def budget(self, cfg) -> int:
        """The step budget of that model (``cfg``: the model config with the plan's overrides)."""
        return cfg.segment.train.max_steps if self.segment_only else cfg.train.max_steps

    @classmethod
    def full(cls) -> "Plan":
        return cls([30, 120, 480])

    @classmethod
    def tiny(cls) -> "Plan":
        return cls([2, 4], train_frames=2, vis_frames=1,
                   data_overrides=["splits.trainval.scenes=2", "splits.test.scenes=1", "camera.per_scene=2",
                                   "camera.width=96", "camera.height=54", "render.samples=1", "render.denoise=false",
                                   "assets.procedural.per_category=3", "shape.resolution=32",
                                   "shape.occupancy_points=2000", "lighting.pool.trainval=2", "lighting.pool.test=2",
                                   "lighting.resolution=[16,32]", "visibility.min_pixels=4"],
                   model_overrides=["train.max_steps=3", "train.log_every=1", "segment.train.max_steps=3",
                                    "segment.train.log_every=1", "data.points=256", "data.workers=0"],
                   predict_overrides=["infer.runs=1", "infer.mesh_resolution=8", "data.points=256"])


class Steps:
    """Runs each step's commands once, into its log, unless its output is already there."""

    def __init__(self, work: Path, total: int, progress: bool):
        self.work, self.logs = work, work / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="fitness", unit="step", file=sys.stderr)

    def run(self, name: str, commands: list[list], done: Path | None = None, counted: bool = True) -> None:
        """``commands``: argument lists whose first item is ``datagen`` or ``refmodel``. A step run
        ahead of its turn (``counted`` False: a run trained to a snapshot) is counted when its turn
        comes and finds it done."""
        import contextlib

        from datagen.cli import main as datagen_main
        from datagen.stopping import STOP_SIGNALS
        from refmodel.cli import main as refmodel_main

        mains = {"datagen": datagen_main, "refmodel": refmodel_main}
        if self.bar:
            self.bar.set_postfix_str(name, refresh=True)
        if done is None or not done.exists():
            log = self.logs / f"{name}.log"
            for cmd in commands:
                with open(log, "a") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
                    print("$", " ".join(map(str, cmd)), flush=True)
                    rc = mains[cmd[0]]([str(c) for c in cmd[1:]])
                if rc != 0:
                    tail = log.read_text().strip().splitlines()[-1:]
                    if rc in {128 + s for s in STOP_SIGNALS}:  # it took a stop signal, kept what it had done
                        print(f"fitness: step {name} stopped (exit {rc}); run the same command to go on",
                              file=sys.stderr)
                        raise SystemExit(rc)
                    raise SystemExit(f"fitness: step {name} failed (exit {rc}): {tail}; see {log}")
        if self.bar and counted:
            self.bar.update(1)

    def at(self, n: int) -> None:
        """Puts the bar at step ``n`` (the lanes' steps are done in other processes)."""
        if self.bar and n != self.bar.n:
            self.bar.n = n
            self.bar.refresh()

    def close(self) -> None:
        if self.bar:
            self.bar.close()


@dataclass
class Job:
    """What each step of a fitness run needs: its plan, its folders, and the runner of its steps."""

    plan: Plan
    work: Path
    data: Path
    steps: Steps

    def run_dir(self, name: str) -> Path:
        return self.work / "runs" / name


def finished(run: Path, steps: int) -> bool:
    import torch

    ckpt = run / "checkpoint.pt"
    return ckpt.exists() and torch.load(ckpt, map_location="cpu", weights_only=True)["step"] >= steps


def kept_rows(rows: list[dict]) -> list[dict]:
    """log.jsonl's rows of the steps the checkpoint holds: a resumed run redoes the steps since its
    checkpoint, so its first row drops the earlier rows of the steps it redoes (and the time
    they took, a pause of the process included)."""
    kept: list[dict] = []
    for r in rows:
        while kept and kept[-1]["step"] >= r["step"]:
            kept.pop()
        kept.append(r)
    return kept


def train_seconds(rows: list[dict]) -> float:
    """Training wall time of the kept rows (steps between lines over their rate)."""
    t, prev = 0.0, 0
    for r in kept_rows(rows):
        t += (r["step"] - prev) / r["steps_per_s"]
        prev = r["step"]
    return t


def data_share(rows: list[dict]) -> dict:
    rows = kept_rows(rows)[1:] or [{}]
    mean = lambda k: sum(r.get(k, 0.0) for r in rows) / len(rows)  # noqa: E731
    return {"data_s": mean("data_s"), "model_s": mean("model_s"), "data_share": mean("data_share")}


def parse(argv) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", default=str(REPO / "runs" / "fitness"))
    p.add_argument("--report", default=str(REPO / "docs"), help="FITNESS.md and images/ go here")
    p.add_argument("--data", help="the generated frames (default WORK/data): another run's, to train the same "
                                  "frames with another --steps")
    p.add_argument("--own-frames", type=int, help="how many of its own training frames each model is scored on "
                                                  "(default 60)")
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
    p.add_argument("--report-only", action="store_true",
                   help="write the report from the scores there are (a run stopped or under way): no step is run")
    p.add_argument("--status", action="store_true",
                   help="print where the run of these options stands (each detector's steps, pace, loss and scores; "
                        "each lane's training time left) from its files, and exit: no step is run")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    for name in ("steps", "seeds", "own_frames", "lanes"):
        value = getattr(a, name)
        if value is not None and value < 1:
            raise SystemExit(f"fitness: --{name.replace('_', '-')} {value}: must be at least 1")
    try:
        a.snapshots = tuple(sorted({int(x) for x in a.snapshots.split(",") if x.strip()}))
    except ValueError:
        raise SystemExit(f"fitness: --snapshots {a.snapshots}: must be steps, comma-separated (6000,12000)") from None
    if any(k < 1 for k in a.snapshots):
        raise SystemExit(f"fitness: --snapshots {','.join(map(str, a.snapshots))}: steps must be at least 1")
    if a.segment_only and (a.snapshots or a.no_bg):
        raise SystemExit("fitness: --snapshots and --no-bg are the detector's; --segment-only trains none")
    return a


def plan_of(a: argparse.Namespace) -> Plan:
    """The sizes, budgets and overrides the command line asks for."""
    plan = Plan.tiny() if a.tiny else Plan.full()
    plan.bg = not a.no_bg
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
            raise SystemExit(f"fitness: --snapshots {','.join(map(str, plan.snapshots))}: steps must be below the "
                             f"detector's budget ({budget} steps), whose last checkpoint is scored anyway")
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
        with OutputLock(work, "fitness run", ".fitness.lock"), stop_on_signals():
            if plan.segment_only:
                total = 1 + 3 * len(runs) + 3
                return run_segment(a, Job(plan, work, data, Steps(work, total, not a.no_progress)))
            total = 1 + (5 + len(plan.snapshots)) * len(runs) + 1 + 3 + 1
            return run_all(a, Job(plan, work, data, Steps(work, total, not a.no_progress)))
    except OutputLocked as e:
        raise SystemExit(f"fitness: {e}") from None
    except Stopped as e:  # the lanes are stopped (in_lanes), each step keeps what it had done
        print(f"fitness: {f'lane {a.only}' if a.only else 'run'} stopped by {e.name}; run the same command to go on",
              file=sys.stderr)
        return e.exit_code


def run_all(a: argparse.Namespace, job: Job) -> int:
    """Every step in order, each skipped where its output is there: frames, training (in lanes),
    scores, the untrained model's, the pictures, the report."""
    plan, work, data, steps = job.plan, job.work, job.data, job.steps
    runs = plan.runs()
    scores = generate_and_train(a, job)
    largest = job.run_dir(Run(plan.sizes[-1]).name)
    untrained = job.run_dir("untrained")
    steps.run("untrained", [["refmodel", "train", "--config", MODEL, "--data", data, "--out", untrained,
                             "--no-progress", *plan.model_overrides, "train.max_steps=1", "train.lr=1e-12",
                             "train.min_lr=1e-12"]], untrained / "checkpoint.pt")
    table = {"untrained": _score(job, "untrained", 0, largest / "seg" / "checkpoint.pt"), **scores}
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


def generate_and_train(a: argparse.Namespace, job: Job) -> dict[str, dict]:
    """The frames, then every run trained and scored (in lanes): the table's trained rows."""
    data = job.data
    job.steps.run("generate", [["datagen", "generate", "--config", DATA, "--out", data, "--resume", "--no-progress",
                                *job.plan.data_overrides]], data / "dataset.json" if _complete(data) else None)
    if a.lanes > 1:
        in_lanes(a, job.plan.runs(), job)
    return train_lane(job, job.plan.runs())


def run_segment(a: argparse.Namespace, job: Job) -> int:
    """--segment-only: the frames, every run's segmentation model and its mask scores, an untrained
    one's, the report."""
    scores = generate_and_train(a, job)
    untrained = job.run_dir("untrained") / "seg"
    job.steps.run("untrained-seg", [["refmodel", "train-seg", "--config", MODEL, "--data", job.data, "--out", untrained,
                                     "--no-progress", *job.plan.model_overrides, "segment.train.max_steps=1",
                                     "segment.train.lr=1e-12", "segment.train.min_lr=1e-12"]],
                  untrained / "checkpoint.pt")
    table = {"untrained": {"frames": 0, **_score_masks(job, "untrained", 0, untrained / "checkpoint.pt")}, **scores}
    job.steps.close()
    (job.work / "fitness-segment.json").write_text(json.dumps(table, indent=1))
    for f in write_report(table, job.work, Path(a.report), job.plan):
        print(f"wrote {f}")
    return 0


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
            _score_snapshot(job, run.name, k, job.run_dir(run.name) / "seg" / "checkpoint.pt", counted=False)
    return {run.name: train_and_score(job, run) for run in runs}


def train_to(job: Job, run: Run, pause_at: int | None = None) -> None:
    """A run's segmentation model, then its detector to step ``pause_at`` (None: its whole budget;
    a detector past that step already is left as it is)."""
    from refmodel.config import load_ref_config

    name, n, out = run.name, run.n, job.run_dir(run.name)
    cfg = load_ref_config(MODEL, job.plan.model_overrides)
    counted = pause_at is None
    train_seg(job, run, counted)
    pause = [f"train.pause_at={pause_at}"] if pause_at else []
    job.steps.run(f"train-{name}", [["refmodel", "train", *_common(job, run), "--out", out, "--resume", f"train.frames={n}",
                                     *pause]], out / "checkpoint.pt" if finished(out, pause_at or cfg.train.max_steps)
                  else None, counted)


def train_seg(job: Job, run: Run, counted: bool = True) -> Path:
    """A run's segmentation model on its first ``n`` frames; its checkpoint."""
    from refmodel.config import load_ref_config

    out = job.run_dir(run.name) / "seg"
    cfg = load_ref_config(MODEL, job.plan.model_overrides)
    job.steps.run(f"train-seg-{run.name}", [["refmodel", "train-seg", *_common(job, run), "--out", out, "--resume",
                                             f"segment.train.frames={run.n}"]],
                  out / "checkpoint.pt" if finished(out, cfg.segment.train.max_steps) else None, counted)
    return out / "checkpoint.pt"


def _common(job: Job, run: Run) -> list:
    """Both trainings' arguments: the model config, the frames, the run's seed, the plan's overrides."""
    return ["--config", MODEL, "--data", job.data, "--no-progress", f"seed={run.seed}", *job.plan.model_overrides]


def segment_and_score(job: Job, run: Run) -> dict:
    """--segment-only: a run's segmentation model and its masks' scores."""
    seg = train_seg(job, run)
    return {"frames": run.n, **_score_masks(job, run.name, run.n, seg), **training_stats(seg.parent)}


def train_and_score(job: Job, run: Run) -> dict:
    """One training size: its segmentation model, its detector, then its scores (with --snapshots,
    the test split's at each snapshot too)."""
    train_to(job, run)
    out = job.run_dir(run.name)
    row = _score(job, run.name, run.n, out / "seg" / "checkpoint.pt")
    return {**row, **training_stats(out)}


def training_stats(run: Path) -> dict:
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    return {"train_seconds": train_seconds(rows), "steps": rows[-1]["step"], "loader": data_share(rows)}


def in_lanes(a, runs: list[Run], job: Job) -> None:
    """The training runs in ``a.lanes`` child processes of one thread each, runs dealt round-robin.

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
    lanes = [",".join(r.name for r in lane) for lane in lanes_of(runs, a.lanes)]
    base = [sys.executable, __file__, "--work", str(work), "--report", str(a.report), "--no-progress",
            *(["--no-bg"] if a.no_bg else []), *(["--tiny"] if a.tiny else []),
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


def lanes_of(runs: list[Run], lanes: int) -> list[list[Run]]:
    """The runs each lane trains in turn, dealt round-robin (so the seeds of a size run side by side)."""
    return [runs[i::lanes] for i in range(min(lanes, len(runs)))]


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

    budget = plan.budget(load_ref_config(MODEL, plan.model_overrides))
    runs = plan.runs()
    state = {r.name: progress(plan.trained(work, r.name)) for r in runs}
    what, scored_as = ("segmentation models", "mask IoU") if plan.segment_only else ("detectors", "part mAP@50")
    lines = [f"fitness {work}: {len(runs)} {what} of {budget} steps in {min(lanes, len(runs))} lanes",
             f"{'model':<12} {'steps':>15} {'s/step':>7} {'loss':>6}  scored ({scored_as}, %)"]
    for name in ["untrained", *state]:
        p = state.get(name, Progress())
        trained = "–" if name == "untrained" else f"{p.step} / {budget}"
        pace = "–" if p.seconds_per_step is None else f"{p.seconds_per_step:.2f}"
        loss = "–" if p.loss is None else f"{p.loss:.1f}"
        scored = [f"{label} {_pct(_at(json.loads(metrics_path(work, name, label).read_text()), *headline(label)), 2)}"
                  for label in score_labels(plan) if metrics_path(work, name, label).exists()]
        lines.append(f"{name:<12} {trained:>15} {pace:>7} {loss:>6}  {', '.join(scored) or '–'}")
    known = [p.seconds_per_step for p in state.values() if p.seconds_per_step]
    paces = {}
    for i, lane in enumerate(lanes_of(runs, lanes), 1):
        logged = [state[r.name].seconds_per_step for r in lane if state[r.name].seconds_per_step]
        pace = paces[i] = logged[-1] if logged else (sum(known) / len(known) if known else None)
        left = sum(max(0, budget - state[r.name].step) for r in lane)
        when = [state[r.name].logged_at for r in lane if state[r.name].logged_at]
        ago = f", last logged {(now - max(when)) / 60:.0f} min ago" if when else ""
        hours = f", about {left * pace / 3600:.1f} h at {pace:.2f} s a step, then its scores" if pace and left else ""
        lines.append(f"lane {i} ({', '.join(r.name for r in lane)}): {left} steps left{hours}{ago}")
    return lines + next_point(plan, runs, state, lanes, paces)


def next_point(plan: Plan, runs: list[Run], state: dict, lanes: int, paces: dict) -> list[str]:
    """The learning curve's next point (curve-first order: every model trains to a snapshot before
    any goes on): which snapshot, and each lane's steps and time to it."""
    ahead = [k for k in plan.snapshots if any(state[r.name].step < k for r in runs)]
    if not ahead:
        return []
    k, parts = ahead[0], []
    for i, lane in enumerate(lanes_of(runs, lanes), 1):
        left = sum(max(0, k - state[r.name].step) for r in lane)
        if left:
            parts.append(f"lane {i} {left} steps" + (f" (about {left * paces[i] / 3600:.1f} h)" if paces[i] else ""))
    return [f"next point of the curve, every model at {k} steps: {', '.join(parts)}, then their scores"]


def done_steps(cfg, plan: Plan, work: Path, runs: list[Run]) -> int:
    """How many of the runs' steps are done (the progress bar of the lanes)."""
    count = 0
    for run in runs:
        out = work / "runs" / run.name
        count += finished(out / "seg", cfg.segment.train.max_steps)
        count += 0 if plan.segment_only else finished(out, cfg.train.max_steps)
        count += sum(metrics_path(work, run.name, label).exists() for label in score_labels(plan))
    return count


def scores_so_far(plan: Plan, work: Path, runs: list[Run]) -> dict:
    """The table of what is scored so far: the rows with any score, their cells that are there."""
    from refmodel.config import load_ref_config

    cfg = load_ref_config(MODEL, plan.model_overrides)
    table = {}
    for name, n in [("untrained", 0), *((r.name, r.n) for r in runs)]:
        row = {"frames": n}
        for label in SEG_SCORES if plan.segment_only else SCORES:
            if metrics_path(work, name, label).exists():
                row[label] = json.loads(metrics_path(work, name, label).read_text())
        for k in plan.snapshots if n else ():
            done = metrics_path(work, name, Scoring.snapshot(k).label)
            if done.exists():
                row.setdefault("curve", {})[str(k)] = json.loads(done.read_text())
        if name != "untrained" and finished(plan.trained(work, name), plan.budget(cfg)):
            row.update(training_stats(plan.trained(work, name)))
        if len(row) > 1:
            table[name] = row
    return table


@dataclass(frozen=True)
class Scoring:
    """One of a model's scores: a split, its first ``frames`` (None: all), a mask source."""

    label: str
    split: str
    mask: str
    frames: int | None = None
    step: int | None = None  # a snapshot's (train.snapshots); None: the run's last checkpoint

    @classmethod
    def snapshot(cls, step: int) -> "Scoring":
        return cls(f"test-{step}", "test", "predicted", step=step)


def _score(job: Job, name: str, n: int, seg: Path) -> dict:
    """A run's three scores: the test split with the predicted mask and with none, and its own frames."""
    row = {"frames": n}
    own = min(job.plan.train_frames, n) if n else job.plan.train_frames
    for sc in (Scoring("test", "test", "predicted"), Scoring("test_bg", "test", "none"),
               Scoring("train", "train", "predicted", own)):
        done = metrics_path(job.work, name, sc.label)
        if sc.label == "test_bg" and not job.plan.bg and not done.exists():
            job.steps.run(f"eval-{name}-{sc.label}", [])  # not scored: the progress bar counts it
            continue
        job.steps.run(f"eval-{name}-{sc.label}", _predict_and_eval(job, name, sc, seg), done)
        row[sc.label] = json.loads(done.read_text())
    for k in job.plan.snapshots if n else ():
        scored = _score_snapshot(job, name, k, seg)
        if scored:
            row.setdefault("curve", {})[str(k)] = scored
    return row


def _score_masks(job: Job, name: str, n: int, seg: Path) -> dict:
    """A segmentation model's masks on the test split and on its own first frames: ``refmodel
    predict --oracle`` (the ground truth's parts, only the mask is the model's), then eval's mask IoU."""
    row = {}
    own = min(job.plan.train_frames, n) if n else job.plan.train_frames
    for sc in (Scoring("seg_test", "test", "predicted"), Scoring("seg_train", "train", "predicted", own)):
        done = metrics_path(job.work, name, sc.label)
        job.steps.run(f"eval-{name}-{sc.label}", _predict_and_eval(job, name, sc, seg), done)
        row[sc.label] = json.loads(done.read_text())
    return row


def _score_snapshot(job: Job, name: str, k: int, seg: Path, counted: bool = True) -> dict | None:
    """The test split's scores of a run's checkpoint at step ``k``; None where it was not kept
    (trained before --snapshots asked for it)."""
    from refmodel.train import snapshot_path

    sc = Scoring.snapshot(k)
    done = metrics_path(job.work, name, sc.label)
    if not done.exists() and not snapshot_path(job.run_dir(name) / "checkpoint.pt", k).exists():
        job.steps.run(f"eval-{name}-{sc.label}", [], counted=counted)
        return None
    job.steps.run(f"eval-{name}-{sc.label}", _predict_and_eval(job, name, sc, seg), done, counted)
    return json.loads(done.read_text())


def _predict_and_eval(job: Job, name: str, sc: Scoring, seg: Path) -> list[list]:
    """Predict the split (its first ``frames``) with a mask source, then eval."""
    pred, ev = job.work / "pred" / f"{name}-{sc.label}", metrics_path(job.work, name, sc.label).parent
    some = ["--frames", sc.frames] if sc.frames else []
    data, split = job.data, sc.split
    from refmodel.train import snapshot_path

    ckpt = job.run_dir(name) / "checkpoint.pt"
    ckpt = snapshot_path(ckpt, sc.step) if sc.step else ckpt
    model = ["--oracle"] if sc.label in SEG_SCORES else ["--checkpoint", ckpt]
    return [["refmodel", "predict", *model, "--seg-checkpoint", seg,
             "--mask", sc.mask, "--data", data, "--split", split, "--out", pred, "--no-progress", *some,
             *job.plan.predict_overrides],
            ["refmodel", "eval", "--data", data, "--pred", pred, "--split", split, "--out", ev, "--name",
             f"{name} {sc.label}", *some]]


def _complete(data: Path) -> bool:
    f = data / "dataset.json"
    return f.exists() and json.loads(f.read_text()).get("complete") is True


def write_report(table: dict, work: Path, report: Path, plan: Plan) -> list[Path]:
    images = report / "images"
    images.mkdir(parents=True, exist_ok=True)
    md = report / "FITNESS.md"
    if plan.segment_only:
        return write_segment_report(table, md, images / f"fitness-segment{plan.tag}.png", plan)
    plot, sheet, curve = (images / f"fitness{plan.tag}{end}" for end in (".png", "-predictions.jpg", "-curve.png"))
    written = [md]
    if any("test" in r for name, r in table.items() if name != "untrained"):  # else an empty plot, under way
        _plot(table, plot, f"cpu-small: unseen test models and own frames{f', {plan.steps} steps' if plan.steps else ''}",
              DETECTOR_SERIES)
        written.append(plot)
    if plan.snapshots:
        _plot_curve(table, curve, plan)
        written.append(curve)
    if (work / "pred" / "vis" / "done").exists():
        _sheet(work / "pred" / "vis", sheet)
        written.append(sheet)
    _tables(table, md, plot, sheet, curve if plan.snapshots else None, plan)
    return written


def write_segment_report(table: dict, md: Path, plot: Path, plan: Plan) -> list[Path]:
    """--segment-only's table, verdict and plot: the masks' scores of every model."""
    head = ("| model | training frames | test mask IoU | precision | recall | own training frames mask IoU "
            "| segmentation steps | training wall time |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, r in table.items():
        m = r.get("seg_test", {}).get("mask", {})
        wall = f"{r['train_seconds'] / 60:.1f} min" if "train_seconds" in r else "–"
        lines.append(f"| {name} | {r['frames']} | {_pct(m.get('iou'))} | {_pct(m.get('precision'))} "
                     f"| {_pct(m.get('recall'))} | {_pct(_at(r, 'seg_train', 'mask', 'iou'))} "
                     f"| {r.get('steps', 1 if name == 'untrained' else '–')} | {wall} |")
    written, budget = [md], f", {plan.steps} steps" if plan.steps else ""
    if any("seg_test" in r for name, r in table.items() if name != "untrained"):
        _plot(table, plot, f"segmentation model{budget}: unseen test models, own frames", SEGMENT_SERIES, log=False)
        written.append(plot)
    body = "\n".join([*lines, "", *verdict(table, _seg_iou, "test mask IoU", with_targets=False)])
    _put_block(md, f"fitness segment table{plan.tag}", body, [("mask IoU against training frames", plot)],
               f"## The segmentation model alone{budget}")
    return written


def _put_block(md: Path, marker: str, body: str, pictures: list[tuple[str, Path]], heading: str) -> None:
    """``body`` between the markers in ``md``, the rest of the file kept; a file without them gets
    ``heading``, the block and the pictures drawn so far at its end."""
    text = md.read_text() if md.exists() else ""
    start, end = f"<!-- {marker} -->", f"<!-- /{marker} -->"
    block = f"{start}\n{body}\n{end}"
    drawn = [(alt, f.name) for alt, f in pictures if f.exists()]
    if start in text and end in text:
        new = "".join(f"\n\n![{alt}](images/{name})" for alt, name in drawn if f"(images/{name})" not in text)
        text = text[: text.index(start)] + block + new + text[text.index(end) + len(end):]
    else:
        links = "\n\n".join(f"![{alt}](images/{name})" for alt, name in drawn)
        text = f"{text.rstrip()}\n\n{heading}\n\n{block}\n\n{links}\n" if text else f"# Consumer fitness\n\n{block}\n\n{links}\n"
    md.write_text(text)


def _pct(v, digits: int = 1) -> str:
    return "–" if v is None or v != v else f"{100 * v:.{digits}f}"


def _at(r: dict, *path):
    """``r[path...]``, or None where the score is not there yet (a report of a run under way)."""
    for key in path:
        if not isinstance(r, dict) or key not in r:
            return None
        r = r[key]
    return r


def _row(name: str, r: dict) -> str:
    k = _at(r, "test", "kinematics") or {}
    deg = lambda v, u: "–" if v is None or v != v else f"{v:.1f}{u}"  # noqa: E731
    wall = f"{r['train_seconds'] / 60:.1f} min" if "train_seconds" in r else "–"
    steps = str(r.get("steps", 1 if name == "untrained" else "–"))
    cells = [_pct(_at(r, "test", "part_map", x)) for x in ("@10", "@25", "@50", "@70", "@90")]
    cells += [_pct(_at(r, "test", "shape_map", x)) for x in ("fscore@80", "cd@5", "iou@25")]
    cells += [f"{deg(k.get('state_revolute_deg'), '°')} / {deg(k.get('state_prismatic_cm'), ' cm')}",
              deg(k.get("oe_deg"), "°"), deg(k.get("md_cm"), " cm"), _pct(k.get("type_accuracy")),
              _pct(_at(r, "test_bg", "part_map", "@50")), _pct(_at(r, "train", "part_map", "@50")),
              _pct(_at(r, "test", "mask", "iou")), steps, wall]
    return f"| {name} | {r['frames']} | " + " | ".join(cells) + " |"


def _tables(table: dict, md: Path, plot: Path, sheet: Path, curve: Path | None, plan: Plan) -> None:
    """The table of this budget between its markers in ``md``; the rest of the file is kept
    (a file without them gets the table and pictures at its end, a missing one is begun; a picture
    made since, the predictions at the run's end, is linked under the table)."""
    head = ("| model | training frames | test part mAP@10 | @25 | @50 | @70 | @90 | shape F@80% | CD@5% | IoU@25% "
            "| State | OE | MD | type accuracy | test mAP@50, no mask (Ours-BG) | own training frames mAP@50 "
            "| mask IoU | detector steps | training wall time |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    lines += [_row(name, r) for name, r in table.items()]
    for name, ref in PAPER_TABLE1.items():
        lines.append(f"| paper Table 1, {name} (reference only) | 20,000 | – | – | – | – | – | {_pct(ref['fscore@80'])} "
                     f"| {_pct(ref['cd@5'])} | {_pct(ref['iou@25'])} | – | – | – | – | – | – | – | – | – |")
    body = "\n".join([*lines, "", *verdict(table), *curve_lines(table, plan)])
    # each picture once it is drawn: the plot with a trained model's end scores, the sheet at the run's end
    pictures = [("test mAP against training frames", plot), ("predictions", sheet)]
    pictures += [("test mAP against detector steps", curve)] if curve else []
    budget = f"{plan.steps} detector steps" if plan.steps else "the model config's step budget"
    _put_block(md, f"fitness table{plan.tag}", body, pictures, f"## Trained for {budget}")


def budget_of(table: dict, plan: Plan) -> int:
    """The detectors' step budget: --steps, or the steps the trained rows hold (the config's)."""
    return plan.steps or max((r.get("steps", 0) for name, r in table.items() if name != "untrained"), default=0)


def at_snapshot(table: dict, k: int) -> dict:
    """The table as its test scores were at snapshot ``k``: the rows scored there (untrained as it is)."""
    out = {name: r for name, r in table.items() if name == "untrained"}
    out.update({name: {**r, "test": r["curve"][str(k)]} for name, r in table.items() if str(k) in r.get("curve", {})})
    return out


def curve_lines(table: dict, plan: Plan) -> list[str]:
    """The learning curve: test part mAP@50 and shape mAP CD@5% at each snapshot and at the end, and
    the claim's verdict at each snapshot."""
    if not plan.snapshots:
        return []
    cols = [*plan.snapshots, budget_of(table, plan)]
    lines = ["", f"Learning curve: test part mAP@50 / shape mAP CD@5%, percent, at snapshots of the same runs "
                 f"(`--snapshots`; the cosine schedule's learning rate is not yet at its floor there, so a snapshot is "
                 f"not a model trained for that budget) and at the end.", "",
             "| model | training frames | " + " | ".join(f"{k} steps" if k else "the end" for k in cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for name, r in table.items():
        if name == "untrained":
            continue
        tests = [r.get("curve", {}).get(str(k)) for k in plan.snapshots] + [r.get("test")]
        cells = [f"{_pct(_at(t, 'part_map', '@50'), 2)} / {_pct(_at(t, 'shape_map', 'cd@5'), 2)}" if t else "–"
                 for t in tests]
        lines.append(f"| {name} | {r['frames']} | " + " | ".join(cells) + " |")
    for k in plan.snapshots:
        lines += ["", f"At {k} steps: " + verdict(at_snapshot(table, k))[0]]
    return lines


def by_size(table: dict, get) -> dict[int, list[float]]:
    """Each training size's values of ``get`` over its seeds (the trained rows scored so far), sizes in order."""
    sizes: dict[int, list[float]] = {}
    for name, r in table.items():
        if name != "untrained" and get(r) is not None:
            sizes.setdefault(r["frames"], []).append(get(r))
    return dict(sorted(sizes.items()))


def _test_map(r: dict):
    return _at(r, "test", "part_map", "@50")


def _seg_iou(r: dict):
    return _at(r, "seg_test", "mask", "iou")


def verdict(table: dict, get=_test_map, what: str = "test part mAP@50", with_targets: bool = True) -> list[str]:
    """Whether the run shows issue 29's claim, in words: ``get`` (test part mAP@50) rises from each
    size to the next by more than the widest spread of a size's seeds, and every seed of the largest
    size is above untrained by more than that spread. Then the largest run's targets."""
    sizes = by_size(table, get)
    spreads = [max(v) - min(v) for v in sizes.values() if len(v) > 1]
    if len(sizes) < 2 or not spreads:
        return ["**Claim**: not judged yet: it needs two sizes scored and a size with two seeds."]
    spread, mean = max(spreads), {n: sum(v) / len(v) for n, v in sizes.items()}
    ns = list(mean)
    steps = [mean[b] - mean[a] for a, b in zip(ns, ns[1:])]
    untrained = get(table.get("untrained", {}))
    rises = all(d > spread for d in steps)
    holds = rises and untrained is not None and min(sizes[ns[-1]]) - untrained > spread
    word = f"{'holds' if holds else 'not shown'}**"
    if rises and untrained is None:  # a run under way: the untrained model is scored with the end scores
        word = "not judged yet** (the sizes rise; the untrained model is not scored yet)"
    each = "; ".join(f"{n} frames {_pct(mean[n], 2)}" + (f" ({', '.join(_pct(v, 2) for v in sizes[n])})" if len(sizes[n]) > 1 else "")
                     for n in ns)
    claim = (f"**Claim** ({what} rises with the training frames, each step more than the widest spread of a "
             f"size's seeds; the largest size above untrained by more than it): **{word}. "
             f"Percent, mean over seeds (each seed): {each}; steps {', '.join(f'{100 * d:+.2f}' for d in steps)}; "
             f"spread {_pct(spread, 2)}; untrained {_pct(untrained, 2)}.")
    return [claim, "", targets(table, ns[-1])] if with_targets else [claim]


def targets(table: dict, n: int) -> str:
    """The issue's targets against every seed of the ``n``-frame run."""
    rows = [r for name, r in table.items() if name != "untrained" and r["frames"] == n]
    reached = {"part mAP@50": [_test_map(r) for r in rows],
               "shape mAP CD@5%": [_at(r, "test", "shape_map", "cd@5") for r in rows]}
    met = all(v is not None and v >= TARGETS[k] for k, vs in reached.items() for v in vs)
    cells = [f"{k} ≥ {100 * TARGETS[k]:.0f}% (reached {', '.join(_pct(v, 2) + '%' for v in vs)})" for k, vs in reached.items()]
    return f"**Targets** of the {n}-frame run: {'; '.join(cells)}: **{'met' if met else 'not met'}**."


DETECTOR_SERIES = (("test part mAP@50", _test_map),
                   ("test shape mAP CD@5%", lambda r: _at(r, "test", "shape_map", "cd@5")),
                   ("test part mAP@50, no mask", lambda r: _at(r, "test_bg", "part_map", "@50")),
                   ("own training frames part mAP@50", lambda r: _at(r, "train", "part_map", "@50")))
SEGMENT_SERIES = (("test mask IoU", _seg_iou), ("own training frames mask IoU", lambda r: _at(r, "seg_train", "mask", "iou")))


def _plot(table: dict, out: Path, title: str, series, log: bool = True) -> None:
    """``series`` (label, value of a row) against the training frames: a line through each size's
    mean over its seeds, an x each seed, untrained dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    for label, get in series:
        sizes = by_size(table, get)
        line, = ax.plot(list(sizes), [100 * sum(v) / len(v) for v in sizes.values()], "o-", label=label)
        several = [(n, 100 * v) for n, vs in sizes.items() if len(vs) > 1 for v in vs]
        ax.plot([n for n, _ in several], [v for _, v in several], "x", color=line.get_color(), ms=9)
        if "untrained" in table and get(table["untrained"]) is not None:
            ax.axhline(100 * get(table["untrained"]), color=line.get_color(), ls=":", lw=1)
    ax.set_xscale("log")
    if log:
        ax.set_yscale("symlog", linthresh=1.0)  # the test's tenths of a percent beside the own frames' tens
        ticks = [0, 0.5, 1, 3, 10, 30, 100]
        ax.set_yticks(ticks, [str(t) for t in ticks])
    ax.set_ylim(0, 100)
    ns = sorted({r["frames"] for name, r in table.items() if name != "untrained"})
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.minorticks_off()
    ax.set_xlabel("training frames (line: mean over seeds, x: each seed; dotted: untrained)")
    ax.set_ylabel("%")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7)
    _save(fig, out)


def _save(fig, out: Path) -> None:
    """The figure written whole or not at all."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(out)


def _plot_curve(table: dict, out: Path, plan: Plan) -> None:
    """Test part mAP@50 against detector steps: a line a size through the means over its seeds, an x each seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    points, shown = [*plan.snapshots, budget_of(table, plan)], set()
    for n in sorted({r["frames"] for name, r in table.items() if name != "untrained"}):
        xs, means, seeds = [], [], []
        for k in points:
            step = at_snapshot(table, k) if k in plan.snapshots else table
            vs = [100 * _test_map(r) for name, r in step.items()
                  if name != "untrained" and r["frames"] == n and _test_map(r) is not None]
            if vs:
                xs.append(k)
                means.append(sum(vs) / len(vs))
                seeds += [(k, v) for v in vs] if len(vs) > 1 else []
        shown.update(xs)
        line, = ax.plot(xs, means, "o-", label=f"{n} frames")
        ax.plot([k for k, _ in seeds], [v for _, v in seeds], "x", color=line.get_color(), ms=9)
    if "untrained" in table and _test_map(table["untrained"]) is not None:
        ax.axhline(100 * _test_map(table["untrained"]), color="grey", ls=":", lw=1, label="untrained")
    ax.set_xticks(sorted(shown), [str(k) for k in sorted(shown)])
    ax.set_xlabel("detector steps (line: mean over seeds, x: each seed)")
    ax.set_ylabel("test part mAP@50, %")
    ax.set_title("cpu-small: unseen test models along the schedule")
    ax.legend(fontsize=7)
    _save(fig, out)


def _sheet(pred: Path, out: Path) -> None:
    from PIL import Image

    pics = sorted(pred.rglob("prediction.png"))
    if not pics:
        raise SystemExit(f"fitness: no --vis pictures under {pred}")
    tiles = [Image.open(p).convert("RGB") for p in pics]
    w = max(t.width for t in tiles)
    sheet = Image.new("RGB", (w, sum(t.height for t in tiles)), "white")
    y = 0
    for t in tiles:
        sheet.paste(t, (0, y))
        y += t.height
    tmp = out.with_name(f".{out.name}.tmp.jpg")
    sheet.save(tmp, quality=85)
    tmp.replace(out)


if __name__ == "__main__":
    sys.exit(main())
