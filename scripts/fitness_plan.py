"""The fitness run's plan and bookkeeping: what to train (sizes, seeds, budgets, overrides), where
each step's output lies (its presence marks the step done), and the runner of the steps.

scripts/fitness.py is the driver; fitness_lanes.py trains, fitness_scoring.py scores,
fitness_report.py writes FITNESS.md.
"""
from __future__ import annotations

import itertools
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODEL = REPO / "configs" / "model" / "cpu-small.yaml"
DATA = REPO / "configs" / "fitness.yaml"


# the paper's Table 1 (SAPIEN models, 20,000 training frames, two A100s for days): a reference row, not this data
PAPER_TABLE1 = {"Ours": {"fscore@80": 0.7477, "cd@5": 0.7739, "iou@25": 0.4135},
                "Ours-BG": {"fscore@80": 0.7422, "cd@5": 0.7571, "iou@25": 0.4006}}
# the test split with the predicted mask, with none (for a masked model an extra), its own frames, val.txt's
SCORES = ("test", "test_bg", "train", "val", "real", "test_sensor")  # real: the PartNet-Mobility fixtures
# (fitness_real.py); test_sensor: the test split read with the sensor's depth (--sensor)
SEG_SCORES = ("seg_test", "seg_train", "seg_real")  # --segment-only: the masks on the test split, its own frames, real
# issue 44's, for the largest run with the predicted mask on unseen test models: where each lies in
# metrics.json and its least value (fractions)
# --sensor: the frames also get depth_sensor.exr (docs/SENSOR.md), the D435 in its 424x240 mode: the nearest of its
# modes to the fitness frames' 320 x 180 (at its native 848x480 the sensor stage took 3 times the colour render)
SENSOR_DATA = ["sensor.kind=stereo", "sensor.resolution=[424,240]"]
TARGETS = {"class-agnostic part mAP@50": (("part_map_agnostic", "@50"), 0.20), "part mAP@50": (("part_map", "@50"), 0.10)}


@dataclass(frozen=True)
class Run:
    """One detector to train: ``n`` training frames, a seed; seed 0 is named ``n<frames>``. ``bg``: the
    paper's Ours-BG, trained and tested on the whole cloud (``data.mask=none``), no segmentation model.
    ``sensor``: both models trained on the sensor's depth (``data.depth=sensor``, --sensor), scored on it."""

    n: int
    seed: int = 0
    bg: bool = False
    sensor: bool = False

    @property
    def name(self) -> str:
        return (f"n{self.n}" + (f"-seed{self.seed}" if self.seed else "") + ("-bg" if self.bg else "")
                + ("-sensor" if self.sensor else ""))

    @property
    def overrides(self) -> list[str]:
        """What its trainings read differently from the plan's other runs."""
        return (["data.mask=none"] if self.bg else []) + (["data.depth=sensor"] if self.sensor else [])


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
    train_frames: int = 10  # own training frames scored, and val.txt's (10: the default plan within its day)
    data_overrides: list[str] = field(default_factory=list)
    model_overrides: list[str] = field(default_factory=list)
    predict_overrides: list[str] = field(default_factory=list)
    vis_frames: int = 4
    bg: bool = True  # also train and score the paper's Ours-BG (no mask in training and at test)
    extra_bg: bool = False  # also score the largest masked model without its mask (an extra)
    steps: int | None = None  # the detector's step budget where not the model config's
    seeds: int = 1  # seeds of every size; with 1, the largest still gets a second one
    snapshots: tuple[int, ...] = ()  # detector steps whose checkpoints are also scored on the test split
    segment_only: bool = False  # the segmentation models alone, their masks scored (no detector)
    real: bool = True  # also score the real-model split (fitness_real.py), where ../shared has the fixtures
    real_overrides: list[str] = field(default_factory=list)  # its data overrides beside data_overrides
    real_models: int | None = None  # the first N fixtures only (None: all 20)
    sensor: bool = False  # frames with sensor depth: the largest size also scored on it, and one trained on it
    sensor_data: list[str] = field(default_factory=lambda: list(SENSOR_DATA))  # the frames' overrides with it

    def runs(self) -> list[Run]:
        """Every size's seeds, the sizes in order, then the largest size's Ours-BG (with ``bg``) and
        its model trained on sensor depth (with ``sensor``), neither with --segment-only; the lanes
        deal them (``lanes_of``)."""
        runs = [Run(n, s) for n in self.sizes for s in range(self.seeds)]
        runs = runs + [Run(self.sizes[-1], 1)] if self.seeds == 1 else runs
        if self.segment_only:
            return runs
        return (runs + ([Run(self.sizes[-1], bg=True)] if self.bg else [])
                + ([Run(self.sizes[-1], sensor=True)] if self.sensor else []))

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
        tiny_frames = ["camera.width=96", "camera.height=54", "render.samples=1", "render.denoise=false",
                       "shape.resolution=32", "shape.occupancy_points=2000", "lighting.pool.trainval=2",
                       "lighting.pool.test=2", "lighting.resolution=[16,32]", "visibility.min_pixels=4"]
        return cls([2, 4], train_frames=2, vis_frames=1, sensor_data=[SENSOR_DATA[0], "sensor.resolution=[106,60]"], real_overrides=["camera.per_scene=1", *tiny_frames], real_models=2,
                   data_overrides=["splits.trainval.scenes=2", "splits.test.scenes=1", "camera.per_scene=2",
                                   "assets.procedural.per_category=3", *tiny_frames],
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
        from datagen.stopping import STOP_SIGNALS

        if self.bar:
            self.bar.set_postfix_str(name, refresh=True)
        if done is None or not done.exists():
            log = self.logs / f"{name}.log"
            for cmd in commands:
                with open(log, "a") as f:
                    print("$", " ".join(map(str, cmd)), file=f, flush=True)
                    rc = run_command(cmd, f)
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

    @property
    def train_list(self) -> Path:
        """The training frames of every size, stratified (its first n are size n's)."""
        return self.work / "lists" / "train-stratified.txt"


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


def training_stats(run: Path) -> dict:
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    return {"train_seconds": train_seconds(rows), "steps": rows[-1]["step"], "loader": data_share(rows)}


@dataclass(frozen=True)
class Scoring:
    """One of a model's scores: a split, its first ``frames`` (None: all), a mask source."""

    label: str
    split: str
    mask: str
    frames: int | None = None
    step: int | None = None  # a snapshot's (train.snapshots); None: the run's last checkpoint
    data: str | None = None  # another dataset than the run's (the real-model split)
    depth: str = "exact"  # data.depth at test: the sensor's (test_sensor)

    @classmethod
    def snapshot(cls, step: int) -> "Scoring":
        return cls(f"test-{step}", "test", "predicted", step=step)


def complete(data: Path) -> bool:
    f = data / "dataset.json"
    return f.exists() and json.loads(f.read_text()).get("complete") is True


def sensor_missing(data: Path) -> bool:
    """Frames generated (complete) without the sensor's depth: --sensor cannot read them."""
    if not complete(data):
        return False
    sensor = json.loads((data / "dataset.json").read_text()).get("config", {}).get("sensor") or {}
    return sensor.get("kind", "none") == "none"


def pct(v, digits: int = 1) -> str:
    return "–" if v is None or v != v else f"{100 * v:.{digits}f}"


def value_at(r: dict, *path):
    """``r[path...]``, or None where the score is not there yet (a report of a run under way)."""
    for key in path:
        if not isinstance(r, dict) or key not in r:
            return None
        r = r[key]
    return r


def common_args(job: Job, run: Run) -> list:
    """Both trainings' arguments: the model config, the frames (the stratified list's first ``n``),
    the run's seed, the plan's overrides."""
    listing = job.train_list
    return ["--config", MODEL, "--data", job.data, "--no-progress", f"seed={run.seed}", f"train.split={listing}",
            f"segment.train.split={listing}", *job.plan.model_overrides, *run.overrides]


def stratified_order(data: Path) -> list[str]:
    """train.txt's frames in an order whose every prefix covers the categories as early as it can:
    blocks, each of the frames (in train.txt's order) that add a category the block lacks, until the
    block holds every category; then the next block. So the 30-frame set holds every trainval category."""
    from datagen.io import Dataset

    ds = Dataset(data)
    left = [(r, {i.category for i in ds.load(r).instances}) for r in ds.frames("train")]
    every, order = set().union(*(c for _, c in left)) if left else set(), []
    while left:
        seen, rest = set(), []
        for ref, cats in left:
            if (cats - seen) and seen != every:
                order.append(ref)
                seen |= cats
            else:
                rest.append((ref, cats))
        if not seen:  # frames without instances: keep their order
            order += [r for r, _ in rest]
            break
        left = rest
    return [f"{r.split}/{r.scene}/{r.frame}" for r in order]


def write_list(path: Path, keys) -> None:
    """A frame list (train.txt's format) written whole or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("".join(k + "\n" for k in keys))
    tmp.replace(path)


def run_command(cmd: list, log) -> int:
    """One ``datagen`` or ``refmodel`` command in its own interpreter, its output into ``log``:
    what it allocates goes with it (run in the lane's process, a lane grew to 12 GB over its
    commands and two lanes starved the machine), and a stop signal to the lane is passed on, so
    the command stops as it would alone and the lane sees its exit status."""
    import signal
    import subprocess

    from datagen.stopping import STOP_SIGNALS

    proc = subprocess.Popen([sys.executable, "-m", str(cmd[0]), *map(str, cmd[1:])], stdout=log,
                            stderr=subprocess.STDOUT)
    old = {s: signal.signal(s, lambda signum, _frame: proc.send_signal(signum)) for s in STOP_SIGNALS}
    try:
        rc = proc.wait()
        # a stop signal to the lane's whole process group can end the command before it takes signals
        return 128 - rc if rc < 0 and -rc in STOP_SIGNALS else rc
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def write_train_list(data: Path, path: Path) -> Path:
    """The stratified list (``stratified_order``), written once beside the run's files."""
    if not path.exists():
        write_list(path, stratified_order(data))
    return path


# seconds on this 2-core machine, one lane, measured on the run of the night of 2026-12-23 with nothing else on the
# machine (docs/FITNESS.md; it took 1 h 54 min): a frame of configs/fitness.yaml generated (853 s for 600); a
# real-model frame (75 s for 20, a scene a model); a step in a one-thread lane beside a second one of the
# segmentation model (300 in 77 to 83 s) and of cpu-small's detector (450 in 511 to 661 s, checkpoints included);
# a frame predicted and scored with a mask (predict 5 to 9 s, eval 9 to 12 s) and without one (Ours-BG: predict
# 9 s, eval under 1 s: one instance a frame, few shapes to compare). Beside other work it all takes up to 1.6x.
# det_step: cpu-small at 2,048 points (issue 44 item 6), 450 steps in 3.8 to 6.1 min in the lanes of the run of
# 2026-12-24 beside other work (1.35 s at 4,096 points before).
# sensor: a frame's sensor stage at 424x240 (0.58 of the colour render, `python -m benchmarks sensor --config
# configs/fitness.yaml`, 2026-12-24: the two-pass infrared views; 1.9 s with the one-render views before).
PACE = {"generate": 1.42, "generate_real": 3.75, "seg_step": 0.27, "det_step": 0.6, "score_masked": 17.0,
        "score_bg": 10.0, "sensor": 0.8}
REAL_CAMERAS = 1  # fitness_real.py's cameras a model: every model once (3 cost 40 min of scoring a day's run)
REAL_FRAMES = 20 * REAL_CAMERAS  # its 20 models (its generation is not skipped by --data)
DAY_BUDGET_HOURS = 2.5  # a run begins and ends in one working day: runs/ does not survive to the next
TEST_FRAMES = 60  # configs/fitness.yaml's test split


def scored_frames(plan: Plan, run: Run) -> dict[str, int]:
    """Frames a run's scorings predict (fitness_scoring.run_scorings), with and without a mask: a
    seed-0 model on the test split, its own frames and val's, the largest masked size's also on the
    real split; a second seed on the test split alone; with extra_bg the largest masked model also
    without its mask; with sensor, the largest masked model also on the test split read with the
    sensor's depth, and the model trained on it there alone; the snapshots on the test split."""
    if run.sensor:
        return {"masked": TEST_FRAMES, "unmasked": 0}
    real = REAL_FRAMES if plan.real and not plan.segment_only else 0
    largest = run.n == plan.sizes[-1]
    frames = TEST_FRAMES + 2 * plan.train_frames + (real if largest and not run.bg else 0) if run.seed == 0 else TEST_FRAMES
    out = {"masked": 0, "unmasked": 0}
    out["unmasked" if run.bg else "masked"] += frames + (0 if run.bg else len(plan.snapshots) * TEST_FRAMES)
    if plan.extra_bg and not plan.segment_only and not run.bg and run.seed == 0 and largest:
        out["unmasked"] += TEST_FRAMES
    if plan.sensor and not plan.segment_only and not run.bg and run.seed == 0 and largest:
        out["masked"] += TEST_FRAMES
    return out


def run_seconds(plan: Plan, cfg, run: Run) -> float:
    """A run's seconds in its lane at ``PACE``: its segmentation model, its detector, its scores."""
    seg = 0 if run.bg else cfg.segment.train.max_steps * PACE["seg_step"]
    det = 0 if plan.segment_only else cfg.train.max_steps * PACE["det_step"]
    n = scored_frames(plan, run)
    return seg + det + n["masked"] * PACE["score_masked"] + n["unmasked"] * PACE["score_bg"]


def lanes_of(plan: Plan, cfg, lanes: int) -> list[list[Run]]:
    """The runs each lane trains in turn, dealt so that the longest lane (``run_seconds``) is as short
    as can be: every dealing tried where there are few (a plan's handful of runs), else the longest
    run first to the lane with the fewest seconds so far; within a lane in the plan's order."""
    runs = plan.runs()
    k = max(1, min(lanes, len(runs)))
    cost = [run_seconds(plan, cfg, r) for r in runs]

    def longest(owner) -> float:
        return max(sum(c for c, o in zip(cost, owner) if o == i) for i in range(k))

    if k ** len(runs) <= 1 << 14:
        owner = min(itertools.product(range(k), repeat=len(runs)), key=longest)
    else:
        load, owner = [0.0] * k, [0] * len(runs)
        for j in sorted(range(len(runs)), key=lambda j: -cost[j]):
            owner[j] = load.index(min(load))
            load[owner[j]] += cost[j]
    return [[r for r, o in zip(runs, owner) if o == i] for i in range(k)]


def estimate_hours(plan: Plan, cfg, lanes: int, frames_to_generate: int) -> dict[str, float]:
    """The plan's hours on 2 cores at ``PACE``: generation, then the longest lane's training and
    scores (``lanes_of``), then the untrained model's test split, in one process."""
    dealt = lanes_of(plan, cfg, lanes)
    real_generate = REAL_FRAMES * PACE["generate_real"] if plan.real else 0
    seconds = [sum(run_seconds(plan, cfg, r) for r in lane) for lane in dealt]
    longest = dealt[seconds.index(max(seconds))]
    train = sum((0 if r.bg else cfg.segment.train.max_steps * PACE["seg_step"])
                + (0 if plan.segment_only else cfg.train.max_steps * PACE["det_step"]) for r in longest)
    per_frame = PACE["generate"] + (PACE["sensor"] if plan.sensor else 0)
    hours = {"generate": (frames_to_generate * per_frame + real_generate) / 3600,
             "train": train / 3600,  # the longest lane's
             "score": (max(seconds) - train + TEST_FRAMES * PACE["score_masked"]) / 3600}
    hours["total"] = sum(hours.values())
    return hours
