"""``refmodel train`` and ``refmodel train-seg``: the paper's optimisation (3DETR's): AdamW,
linear warm-up then cosine decay, gradient clipping, mixed precision on a GPU; checkpoints to
resume from, a progress bar and a JSON-lines log of every loss term. One loop (``fit``) trains
both the detector and the segmentation model.

A run folder holds ``config.yaml`` (the resolved config), ``checkpoint.pt`` (model,
optimizer, step; written atomically every ``checkpoint_every`` steps, at the end and when a
stop signal comes), a copy of it at each of ``train.snapshots``' steps (checkpoint-STEP.pt,
a learning curve's points; ``train.pause_at`` stops the run at a step of its schedule, for
``--resume`` to go on later) and ``log.jsonl`` (one line per ``log_every`` steps: step, epoch,
lr, steps/s, seconds per step waiting for data and in the model, and every loss term averaged
over those steps). A checkpoint holds tensors and plain data only and is read with
``weights_only=True``: a file from elsewhere cannot run code.

An optimizer step sees ``batch`` x processes x ``accumulate`` frames: ``torchrun`` starts one
process per GPU (distributed.py), each loading its share of the step's frames; accumulation
runs several micro-batches before the step. Every loss term divides by the counts of the whole
step (criterion.py), so either way the gradient is the large batch's.
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
import yaml
from datagen.io import OutputLock, OutputLocked
from torch import nn

from .checkpoint import (CheckpointError, checkpoint_config, read_checkpoint, restore, same_architecture,
                         save_checkpoint, snapshot_path)
from .config import RefConfig, TrainConfig, with_overrides
from .criterion import Criterion
from .data import DataError, FrameDataset, SegmentDataset, collate, collate_images, to_device
from .distributed import Processes
from .model import PartDetector
from .segment import DeepLabV3Plus, SegmentStep


def pick_device(pref: str) -> torch.device:
    if pref == "cuda" or (pref == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def lr_at(step: int, total: int, warmup: int, base: float, low: float) -> float:
    """Linear warm-up from ``low`` to ``base`` over ``warmup`` steps, then cosine down to ``low``."""
    if step < warmup:
        return low + (base - low) * step / max(1, warmup)
    t = (step - warmup) / max(1, total - warmup)
    return low + 0.5 * (base - low) * (1 + math.cos(math.pi * min(1.0, t)))


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class TrainingStopped(Exception):
    """A stop signal ended training after the step in flight; its checkpoint is on disk."""

    def __init__(self, signum: int, step: int, checkpoint: Path):
        self.signum, self.step, self.checkpoint = signum, step, checkpoint
        super().__init__(f"stopped by {signal.Signals(signum).name} at step {step}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


@contextmanager
def stop_requests():
    """A list that a stop signal appends to, for the loop to end after its step; a second signal
    exits at once (the last checkpoint, written atomically, stays whole). A signal ignored on
    entry stays ignored (``nohup``'s SIGHUP, the SIGINT of a fitness lane, which its driver stops)."""
    asked: list[int] = []

    def handler(signum, frame):
        if asked:
            os._exit(128 + signum)
        asked.append(signum)

    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s in STOP_SIGNALS:
        if previous[s] is not signal.SIG_IGN:
            signal.signal(s, handler)
    try:
        yield asked
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _leave_signals_to_parent(_worker_id: int) -> None:
    """A loader worker ignores the terminal's SIGINT and SIGHUP: the trainer stops it in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)


def build_optimizer(model: nn.Module, tc: TrainConfig) -> torch.optim.Optimizer:
    decay = [p for p in model.parameters() if p.ndim > 1]
    rest = [p for p in model.parameters() if p.ndim <= 1]
    return torch.optim.AdamW([{"params": decay, "weight_decay": tc.weight_decay},
                              {"params": rest, "weight_decay": 0.0}], lr=tc.lr)


def build(cfg: RefConfig, device) -> tuple[PartDetector, torch.optim.Optimizer]:
    torch.manual_seed(cfg.seed)
    model = PartDetector(cfg.model).to(device)
    return model, build_optimizer(model, cfg.train)


@dataclass
class Task:
    """What ``fit`` trains. ``step`` (a module holding ``model``) maps a batch and the step's
    counts to (loss, terms); ``counts`` gives a batch's share of those counts (criterion.py)."""

    model: nn.Module
    step: nn.Module
    dataset: torch.utils.data.Dataset
    collate: Callable
    counts: Callable[[dict], torch.Tensor]
    train: TrainConfig
    config_section: str  # the config keys the checkpoint's model must share on resume


class DetectorStep(nn.Module):
    """The detector and its criterion as one module, so data parallelism sees the whole loss."""

    def __init__(self, model: PartDetector, criterion: Criterion):
        super().__init__()
        self.model, self.criterion = model, criterion

    def forward(self, batch: dict, norm: torch.Tensor):
        out = self.model(batch["xyz"], batch["features"], refine_all=True)
        return self.criterion(self.model, out, batch, norm)


def train(cfg: RefConfig, data: str | Path, out: str | Path, resume: bool = False, progress: bool = True) -> dict:
    """The detector on a dataset's ``train.split`` frames; refused where the config's augmentation
    moves the targets off their points (alignment.py) on its first frames. The check reads the
    exact depth: a sensor's depth is off its labels by its own error (docs/SENSOR.md), which is
    what training on it is for, not an augmentation's fault."""
    from . import alignment

    ds = FrameDataset(data, cfg.train.split, cfg, train=True, frames=cfg.train.frames)
    exact = ds if cfg.data.depth == "exact" else FrameDataset(data, cfg.train.split, with_overrides(
        cfg, ["data.depth=exact"]), train=True, frames=cfg.train.frames)
    found = alignment.check(exact, epochs=2, frames=4)
    if found.share < alignment.REQUIRED:
        raise DataError(f"config {cfg.name}: its augmentation (data.augment) moves the labels off their points: "
                        f"{found}, under {100 * alignment.REQUIRED:.0f}% (refmodel/alignment.py); not trained")
    torch.manual_seed(cfg.seed)
    model = PartDetector(cfg.model)
    criterion = Criterion(cfg)
    task = Task(model, DetectorStep(model, criterion), ds, collate,
                lambda b: criterion.counts(b["targets"], cfg.model.queries), cfg.train, "model")
    return fit(task, cfg, Path(out), "checkpoint.pt", resume, progress)


def train_segmentation(cfg: RefConfig, data: str | Path, out: str | Path, resume: bool = False,
                       progress: bool = True) -> dict:
    """The foreground segmentation model (``segment``) on the same frames."""
    tc = cfg.segment.train
    ds = SegmentDataset(data, tc.split, cfg, train=True, frames=tc.frames)
    torch.manual_seed(cfg.seed)
    model = DeepLabV3Plus(cfg.segment)
    step = SegmentStep(model)
    task = Task(model, step, ds, collate_images, step.counts, tc, "segment")
    return fit(task, cfg, Path(out), "checkpoint.pt", resume, progress)


def epoch_share(n: int, per_step: int, steps: int, seed: int, epoch: int, procs: Processes) -> list[int]:
    """This process's frames of an epoch, in order: a seeded permutation cut to whole steps;
    process r takes every world-th from the r-th, so the processes' batches at a step together
    are the frames one process with world x batch would see."""
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed * 100003 + epoch)).tolist()
    order = order[: steps * per_step] if n >= per_step else order
    return order[procs.rank::procs.world]


@dataclass
class Stepper:
    """The optimizer's side of a step: the (data-parallel) step module, optimizer, gradient scaler,
    the processes, mixed precision."""

    module: nn.Module
    opt: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    procs: Processes
    amp: bool
    dtype: torch.dtype

    @classmethod
    def build(cls, task: Task, opt, procs: Processes) -> "Stepper":
        device, tc = procs.device, task.train
        amp = tc.amp == "on" or (tc.amp == "auto" and device.type == "cuda")
        dtype = torch.bfloat16 if device.type == "cuda" and torch.cuda.is_bf16_supported() else torch.float16
        scaler = torch.amp.GradScaler("cuda", enabled=amp and dtype == torch.float16 and device.type == "cuda")
        return cls(procs.wrap(task.step.to(device)), opt, scaler, procs, amp, dtype)


@dataclass
class Schedule:
    """Steps of a run: per epoch (whole steps of batch x processes x accumulate frames), in all,
    of warm-up."""

    per_step: int
    per_epoch: int
    total: int
    warmup: int

    @classmethod
    def of(cls, frames: int, tc: TrainConfig, world: int) -> "Schedule":
        per_step = tc.batch * world * tc.accumulate
        per_epoch = max(1, frames // per_step)
        total = tc.max_steps or tc.epochs * per_epoch
        warmup = tc.warmup_steps if tc.warmup_steps is not None else int(tc.warmup_epochs * per_epoch)
        return cls(per_step, per_epoch, total, min(warmup, total // 2))


def _resume(task: Task, opt, ckpt: Path, given: dict, device) -> dict:
    """The checkpoint's model and optimizer (its model must be the config's); returns its state."""
    state = read_checkpoint(ckpt, device)
    same_architecture(state["config"].get(task.config_section, {}), given[task.config_section], ckpt,
                      task.config_section)
    restore(task.model, state["model"], ckpt, "detector" if task.config_section == "model" else "segmentation model")
    opt.load_state_dict(state["optimizer"])
    return state


def random_state() -> dict:
    """torch's random streams (dropout's draws), kept in a checkpoint."""
    cuda = {"cuda_rng": torch.cuda.get_rng_state()} if torch.cuda.is_available() and torch.cuda.is_initialized() else {}
    return {"rng": torch.get_rng_state(), **cuda}


def seed_draws(seed: int, step: int, procs: Processes, saved: dict | None) -> None:
    """Where torch's random draws go on from: a single process resumed takes up the streams its
    checkpoint kept, so a run stopped (or paused) and resumed is the run never stopped, bit for bit;
    processes of torchrun (whose checkpoint keeps the first one's) a seed of their rank and step."""
    if saved and "rng" in saved and procs.world == 1:
        torch.set_rng_state(saved["rng"].cpu())
        if "cuda_rng" in saved and procs.device.type == "cuda":
            torch.cuda.set_rng_state(saved["cuda_rng"].cpu())
        return
    torch.manual_seed(seed * 1000 + procs.rank + 7919 * step)  # dropout differs by process and resume


TRAIN_LOCK = ".refmodel.lock"


@contextmanager
def writer_lock(out: Path, procs: Processes):
    """``out`` locked by the first process for the run, so a second training into the folder stops
    at once instead of mixing its checkpoint and log with this one's. Every process learns of a
    refusal (none is left waiting on the others)."""
    lock, refused = OutputLock(out, "refmodel training", TRAIN_LOCK), None
    if procs.main:
        try:
            lock.__enter__()
        except OutputLocked as e:
            refused = e
    if procs.sum(torch.tensor([float(refused is not None)], device=procs.device)).item():
        raise refused or OutputLocked(f"{out} is being written by another refmodel training")
    try:
        yield
    finally:
        lock.__exit__()


def fit(task: Task, cfg: RefConfig, out: Path, name: str, resume: bool, progress: bool) -> dict:
    with stop_requests() as asked, ExitStack() as held:  # before any file is written: a signal from then on stops in order
        tc = task.train
        out.mkdir(parents=True, exist_ok=True)
        procs = Processes.from_env(pick_device(tc.device))
        held.callback(procs.close)
        held.enter_context(writer_lock(out, procs))
        sched = Schedule.of(len(task.dataset), tc, procs.world)
        opt = build_optimizer(task.model.to(procs.device), tc)
        ckpt, given = out / name, json.loads(cfg.model_dump_json())
        if not resume and ckpt.exists():  # its log would go on with this run's lines, its checkpoint be replaced
            raise DataError(f"--out {out}: holds a run ({name}); --resume goes on from it, or train into another --out")
        saved = _resume(task, opt, ckpt, given, procs.device) if resume and ckpt.exists() else None
        step = saved["step"] if saved else 0
        seed_draws(cfg.seed, step, procs, saved)
        stepper = Stepper.build(task, opt, procs)
        if procs.main:
            (out / "config.yaml").write_text(yaml.safe_dump(given, sort_keys=False))
        run = _RunLog(out, sched.total, step, f"train {task.config_section}", progress=progress and procs.main,
                      main=procs.main)
        task.model.train()
        last: dict = {}
        end = min(sched.total, tc.pause_at or sched.total)
        try:
            while step < end:
                epoch, before = step // sched.per_epoch, step
                for micro in _epoch_batches(task, cfg, sched, epoch, step, procs):
                    lr = lr_at(step, sched.total, sched.warmup, tc.lr, tc.min_lr)
                    t1 = time.perf_counter()
                    last = one_step(task, stepper, micro.batches, lr)
                    step += 1
                    stop = bool(procs.sum(torch.tensor([float(len(asked))], device=procs.device)).item())
                    run.step(step, epoch, lr, last, data_s=micro.seconds, model_s=time.perf_counter() - t1,
                             last=stop or step == end, every=tc.log_every)
                    snap = step in tc.snapshots
                    if procs.main and (step % tc.checkpoint_every == 0 or step == end or stop or snap):
                        state = dict(model=task.model.state_dict(), optimizer=opt.state_dict(), step=step,
                                     config=given, **random_state())
                        save_checkpoint(ckpt, **state)
                        if snap:
                            save_checkpoint(snapshot_path(ckpt, step), **state)
                    if stop:
                        raise TrainingStopped(asked[0] if asked else signal.SIGTERM, step, ckpt)
                    if step >= end:
                        break
                if step == before:
                    raise DataError(f"epoch {epoch} gave no batch ({len(task.dataset)} frames)")
        finally:
            run.close()
    if asked:  # it came after the loop's last look (the last checkpoint's writing): the run is whole, and stopped
        raise TrainingStopped(asked[0], step, ckpt)
    return {"steps": step, "total": sched.total, "last": last, "checkpoint": str(ckpt), "main": procs.main}


@dataclass
class _Micro:
    batches: list[dict]
    seconds: float  # waiting for them


def _epoch_batches(task: Task, cfg: RefConfig, sched: Schedule, epoch: int, step: int, procs: Processes):
    """This process's micro-batches of the epoch's remaining steps (an epoch resumed in the middle
    starts where it stopped), each step's together with the seconds spent waiting for them."""
    tc = task.train
    task.dataset.epoch = epoch
    share = epoch_share(len(task.dataset), sched.per_step, sched.per_epoch, cfg.seed, epoch, procs)
    done = (step - epoch * sched.per_epoch) * tc.batch * tc.accumulate
    loader = torch.utils.data.DataLoader(task.dataset, batch_size=tc.batch, sampler=share[done:],
                                         collate_fn=task.collate, num_workers=cfg.data.workers,
                                         worker_init_fn=_leave_signals_to_parent,
                                         generator=torch.Generator().manual_seed(epoch))  # not dropout's stream
    batches = iter(loader)
    for _ in range(sched.per_epoch - (step - epoch * sched.per_epoch)):
        t0 = time.perf_counter()
        micro = [b for b in (next(batches, None) for _ in range(tc.accumulate)) if b is not None]
        if not micro:
            return
        yield _Micro(micro, time.perf_counter() - t0)


def keep_log_to(path: Path, step: int) -> None:
    """A run resumed from its checkpoint at ``step`` logs again what it did after it (a killed run
    logged steps past its last checkpoint): the log keeps its lines up to ``step``, so each step
    is logged once. A fresh run (step 0) starts an empty log."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= step:
                kept.append(line)
        except (ValueError, KeyError, TypeError):  # a line cut by the kill
            continue
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("".join(f"{x}\n" for x in kept))
    tmp.replace(path)


class _RunLog:
    """The first process's log.jsonl and progress bar."""

    def __init__(self, out: Path, total: int, step: int, desc: str, *, progress: bool, main: bool):
        self.meter = Meter(step)
        if main:
            keep_log_to(out / "log.jsonl", step)
        self.log = open(out / "log.jsonl", "a") if main else None
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=step, desc=desc, unit="step", file=sys.stderr)

    def step(self, step: int, epoch: int, lr: float, terms: dict, *, data_s: float, model_s: float, last: bool,
             every: int) -> None:
        self.meter.add(terms, data_s, model_s)
        if self.log is not None and (step % every == 0 or last):
            self.log.write(json.dumps({"step": step, "epoch": epoch, "lr": lr, **self.meter.flush(step)}) + "\n")
            self.log.flush()
        if self.bar:
            self.bar.set_postfix(loss=f"{terms['total']:.3f}", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar:
            self.bar.close()
        if self.log is not None:
            self.log.close()


def one_step(task: Task, stepper: Stepper, micro: list[dict], lr: float) -> dict[str, float]:
    """One optimizer step over the micro-batches (each process its own); returns the step's loss
    terms (of the whole step: summed over micro-batches and processes)."""
    procs, opt, scaler = stepper.procs, stepper.opt, stepper.scaler
    device = procs.device
    norm = procs.sum(sum(task.counts(b) for b in micro).to(device)) / procs.world
    for g in opt.param_groups:
        g["lr"] = lr
    opt.zero_grad(set_to_none=True)
    terms: dict[str, float] = {}
    for j, batch in enumerate(micro):
        sync = j == len(micro) - 1 or procs.world == 1
        with (nullcontext() if sync else stepper.module.no_sync()):
            with torch.autocast(device.type, dtype=stepper.dtype, enabled=stepper.amp):
                loss, t = stepper.module(to_device(batch, device), norm)
            scaler.scale(loss).backward()
        for k, v in t.items():
            terms[k] = terms.get(k, 0.0) + v
    scaler.unscale_(opt)
    torch.nn.utils.clip_grad_norm_(task.model.parameters(), task.train.grad_clip)
    scaler.step(opt)
    scaler.update()
    keys = sorted(terms)
    summed = procs.sum(torch.tensor([terms[k] for k in keys], dtype=torch.float64, device=device)) / procs.world
    return dict(zip(keys, summed.tolist()))


class Meter:
    """Loss terms and seconds (waiting for data, in the model) averaged between log lines."""

    def __init__(self, step: int):
        self.since, self.t, self.acc, self.data, self.model = step, time.perf_counter(), {}, 0.0, 0.0

    def add(self, terms: dict, data_s: float, model_s: float) -> None:
        for k, v in terms.items():
            self.acc[k] = self.acc.get(k, 0.0) + v
        self.data += data_s
        self.model += model_s

    def flush(self, step: int) -> dict:
        n = max(step - self.since, 1)
        now = time.perf_counter()
        row = {"steps_per_s": n / max(now - self.t, 1e-9), "data_s": self.data / n, "model_s": self.model / n,
               "data_share": self.data / max(self.data + self.model, 1e-12), **{k: v / n for k, v in self.acc.items()}}
        self.since, self.t, self.acc, self.data, self.model = step, now, {}, 0.0, 0.0
        return row


def load_detector(checkpoint: str | Path, device=None) -> tuple[PartDetector, RefConfig]:
    """The detector of a checkpoint, in eval mode, with its config."""
    path = Path(checkpoint)
    state = read_checkpoint(path, device or "cpu")
    cfg = checkpoint_config(state, path)
    model = PartDetector(cfg.model)
    restore(model, state["model"], path, "detector")
    return model.to(device or "cpu").eval(), cfg


def load_segmenter(checkpoint: str | Path, device=None) -> DeepLabV3Plus:
    """The segmentation model of a ``train-seg`` checkpoint, in eval mode."""
    path = Path(checkpoint)
    state = read_checkpoint(path, device or "cpu")
    cfg = checkpoint_config(state, path)
    model = DeepLabV3Plus(cfg.segment)
    restore(model, state["model"], path, "segmentation model")
    return model.to(device or "cpu").eval()
