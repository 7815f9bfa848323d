"""``refmodel train`` and ``refmodel train-seg``: the paper's optimisation (3DETR's): AdamW,
linear warm-up then cosine decay, gradient clipping, mixed precision on a GPU; checkpoints to
resume from, a progress bar and a JSON-lines log of every loss term. One loop (``fit``) trains
both the detector and the segmentation model.

A run folder holds ``config.yaml`` (the resolved config), ``checkpoint.pt`` (model,
optimizer, step; written atomically every ``checkpoint_every`` steps, at the end and when a
stop signal comes) and ``log.jsonl`` (one line per ``log_every`` steps: step, epoch, lr,
steps/s, seconds per step waiting for data and in the model, and every loss term averaged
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
import pickle
import signal
import sys
import time
import warnings
import zipfile
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
import yaml
from torch import nn

from .config import Config, TrainConfig
from .criterion import Criterion
from .data import FrameDataset, SegmentDataset, collate, collate_images, to_device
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
    exits at once (the last checkpoint, written atomically, stays whole)."""
    asked: list[int] = []

    def handler(signum, frame):
        if asked:
            os._exit(128 + signum)
        asked.append(signum)

    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s in STOP_SIGNALS:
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


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, truncated, not ours, or of another model."""


def save_checkpoint(path: Path, **state) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def read_checkpoint(path: str | Path, device="cpu") -> dict:
    """A checkpoint's tensors and plain data (``weights_only``: a pickled object is refused, never
    run), or one line saying why it cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with warnings.catch_warnings():  # torch's notes on odd files; the one line below says what is wrong
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__
        raise CheckpointError(f"checkpoint {path}: refused, it holds more than tensors and plain data and could run "
                              f"code ({first[:160]})") from None
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: truncated or not a checkpoint ({e.__class__.__name__}: "
                              f"{str(e).splitlines()[0][:160] if str(e) else ''})") from None
    if not isinstance(state, dict) or not {"model", "config"} <= set(state):
        raise CheckpointError(f"checkpoint {path}: not a refmodel checkpoint (no 'model' and 'config' entries)")
    return state


def checkpoint_config(state: dict, path: Path) -> Config:
    from .config import ConfigError, validate_config

    try:
        return validate_config(state["config"])
    except ConfigError as e:
        raise CheckpointError(f"checkpoint {path}: its {str(e).removeprefix('config error: ')}") from None


def restore(module: nn.Module, weights: dict, path: Path) -> None:
    try:
        module.load_state_dict(weights)
    except (RuntimeError, TypeError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {path}: its weights do not fit the model "
                              f"({str(e).strip().splitlines()[-1].strip()[:200]})") from None


def same_architecture(saved: dict, given: dict, path: Path, section: str) -> None:
    """A resumed run's model must be the checkpoint's: one line naming the first key that differs."""
    for k in given:
        if saved.get(k) != given[k]:
            raise CheckpointError(f"checkpoint {path} holds another model ({section}.{k}: {json.dumps(saved.get(k))} "
                                  f"in the checkpoint, {json.dumps(given[k])} given)")


def build_optimizer(model: nn.Module, tc: TrainConfig) -> torch.optim.Optimizer:
    decay = [p for p in model.parameters() if p.ndim > 1]
    rest = [p for p in model.parameters() if p.ndim <= 1]
    return torch.optim.AdamW([{"params": decay, "weight_decay": tc.weight_decay},
                              {"params": rest, "weight_decay": 0.0}], lr=tc.lr)


def build(cfg: Config, device) -> tuple[PartDetector, torch.optim.Optimizer]:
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


def train(cfg: Config, data: str | Path, out: str | Path, resume: bool = False, progress: bool = True) -> dict:
    """The detector on a dataset's ``train.split`` frames."""
    ds = FrameDataset(data, cfg.train.split, cfg, train=True, frames=cfg.train.frames)
    torch.manual_seed(cfg.seed)
    model = PartDetector(cfg.model)
    criterion = Criterion(cfg)
    task = Task(model, DetectorStep(model, criterion), ds, collate,
                lambda b: criterion.counts(b["targets"], cfg.model.queries), cfg.train, "model")
    return fit(task, cfg, Path(out), "checkpoint.pt", resume, progress)


def train_segmentation(cfg: Config, data: str | Path, out: str | Path, resume: bool = False,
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


def fit(task: Task, cfg: Config, out: Path, name: str, resume: bool, progress: bool) -> dict:
    tc = task.train
    out.mkdir(parents=True, exist_ok=True)
    procs = Processes.from_env(pick_device(tc.device))
    device = procs.device
    n = len(task.dataset)
    per_step = tc.batch * procs.world * tc.accumulate
    spe = max(1, n // per_step)  # optimizer steps per epoch
    total = tc.max_steps or tc.epochs * spe
    warmup = min(int(tc.warmup_epochs * spe), total // 2)
    model = task.model.to(device)
    opt = build_optimizer(model, tc)
    step, ckpt = 0, out / name
    given = json.loads(cfg.model_dump_json())
    if resume and ckpt.exists():
        state = read_checkpoint(ckpt, device)
        same_architecture(state["config"].get(task.config_section, {}), given[task.config_section], ckpt,
                          task.config_section)
        restore(model, state["model"], ckpt)
        opt.load_state_dict(state["optimizer"])
        step = state["step"]
    torch.manual_seed(cfg.seed * 1000 + procs.rank + 7919 * step)  # dropout differs by process and resume
    step_module = procs.wrap(task.step.to(device))
    if procs.main:
        (out / "config.yaml").write_text(yaml.safe_dump(given, sort_keys=False))
    amp = tc.amp == "on" or (tc.amp == "auto" and device.type == "cuda")
    dtype = torch.bfloat16 if device.type == "cuda" and torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=amp and dtype == torch.float16 and device.type == "cuda")
    log = open(out / "log.jsonl", "a") if procs.main else None
    bar = None
    if progress and procs.main:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=step, desc=f"train {task.config_section}", unit="step", file=sys.stderr)
    model.train()
    meter = Meter(step)
    last: dict = {}

    def save():
        if procs.main:
            save_checkpoint(ckpt, model=model.state_dict(), optimizer=opt.state_dict(), step=step, config=given,
                            rng=torch.get_rng_state())

    try:
        with stop_requests() as asked:
            while step < total:
                epoch = step // spe
                task.dataset.epoch = epoch
                share = epoch_share(n, per_step, spe, cfg.seed, epoch, procs)
                done = (step - epoch * spe) * tc.batch * tc.accumulate  # resumed in the middle of an epoch
                loader = torch.utils.data.DataLoader(task.dataset, batch_size=tc.batch, sampler=share[done:],
                                                     collate_fn=task.collate, num_workers=cfg.data.workers,
                                                     worker_init_fn=_leave_signals_to_parent)
                batches = iter(loader)
                while step < total and step < (epoch + 1) * spe:
                    t0 = time.perf_counter()
                    micro = [b for b in (next(batches, None) for _ in range(tc.accumulate)) if b is not None]
                    if not micro:
                        break
                    t1 = time.perf_counter()
                    lr = lr_at(step, total, warmup, tc.lr, tc.min_lr)
                    last = one_step(task, step_module, opt, scaler, micro, procs, tc, lr, amp, dtype)
                    step += 1
                    meter.add(last, t1 - t0, time.perf_counter() - t1)
                    stop = bool(procs.sum(torch.tensor([float(len(asked))], device=device)).item())
                    if log is not None and (step % tc.log_every == 0 or step == total or stop):
                        log.write(json.dumps({"step": step, "epoch": epoch, "lr": lr, **meter.flush(step)}) + "\n")
                        log.flush()
                    if bar:
                        bar.set_postfix(loss=f"{last['total']:.3f}", refresh=False)
                        bar.update(1)
                    if step % tc.checkpoint_every == 0 or step == total or stop:
                        save()
                    if stop:
                        raise TrainingStopped(asked[0] if asked else signal.SIGTERM, step, ckpt)
    finally:
        if bar:
            bar.close()
        if log is not None:
            log.close()
        procs.close()
    return {"steps": step, "last": last, "checkpoint": str(ckpt), "main": procs.main}


def one_step(task: Task, step_module: nn.Module, opt, scaler, micro: list[dict], procs: Processes, tc: TrainConfig,
             lr: float, amp: bool, dtype) -> dict[str, float]:
    """One optimizer step over the micro-batches (each process its own); returns the step's loss
    terms (of the whole step: summed over micro-batches and processes)."""
    device = procs.device
    norm = procs.sum(sum(task.counts(b) for b in micro).to(device)) / procs.world
    for g in opt.param_groups:
        g["lr"] = lr
    opt.zero_grad(set_to_none=True)
    terms: dict[str, float] = {}
    for j, batch in enumerate(micro):
        sync = j == len(micro) - 1 or procs.world == 1
        with (nullcontext() if sync else step_module.no_sync()):
            with torch.autocast(device.type, dtype=dtype, enabled=amp):
                loss, t = step_module(to_device(batch, device), norm)
            scaler.scale(loss).backward()
        for k, v in t.items():
            terms[k] = terms.get(k, 0.0) + v
    scaler.unscale_(opt)
    torch.nn.utils.clip_grad_norm_(task.model.parameters(), tc.grad_clip)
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


def load_model(checkpoint: str | Path, device=None) -> tuple[PartDetector, Config]:
    """The detector of a checkpoint, in eval mode, with its config."""
    path = Path(checkpoint)
    state = read_checkpoint(path, device or "cpu")
    cfg = checkpoint_config(state, path)
    model = PartDetector(cfg.model)
    restore(model, state["model"], path)
    return model.to(device or "cpu").eval(), cfg


def load_segmenter(checkpoint: str | Path, device=None) -> DeepLabV3Plus:
    """The segmentation model of a ``train-seg`` checkpoint, in eval mode."""
    path = Path(checkpoint)
    state = read_checkpoint(path, device or "cpu")
    cfg = checkpoint_config(state, path)
    model = DeepLabV3Plus(cfg.segment)
    restore(model, state["model"], path)
    return model.to(device or "cpu").eval()
