"""``refmodel train``: the paper's optimisation (3DETR's): AdamW, linear warm-up then cosine
decay, gradient clipping, mixed precision on a GPU; checkpoints to resume from, a progress
bar and a JSON-lines log of every loss term.

A run folder holds ``config.yaml`` (the resolved config), ``checkpoint.pt`` (model,
optimizer, step; written atomically every ``checkpoint_every`` steps and at the end) and
``log.jsonl`` (one line per ``log_every`` steps: step, epoch, lr, steps/s, and every loss term
averaged over those steps).
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import torch
import yaml

from .config import Config
from .criterion import Criterion
from .data import FrameDataset, collate, to_device
from .model import PartDetector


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


def save_checkpoint(path: Path, **state) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def build(cfg: Config, device) -> tuple[PartDetector, torch.optim.Optimizer]:
    torch.manual_seed(cfg.seed)
    model = PartDetector(cfg.model).to(device)
    decay = [p for n, p in model.named_parameters() if p.ndim > 1]
    rest = [p for n, p in model.named_parameters() if p.ndim <= 1]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": cfg.train.weight_decay},
                             {"params": rest, "weight_decay": 0.0}], lr=cfg.train.lr)
    return model, opt


def train(cfg: Config, data: str | Path, out: str | Path, resume: bool = False, progress: bool = True) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    device = pick_device(cfg.train.device)
    ds = FrameDataset(data, cfg.train.split, cfg, train=True, frames=cfg.train.frames)
    tc = cfg.train
    drop_last = len(ds) >= tc.batch
    spe = len(ds) // tc.batch if drop_last else 1  # batches per epoch, as the loader gives them
    total = tc.max_steps or tc.epochs * spe
    warmup = min(int(tc.warmup_epochs * spe), total // 2)
    model, opt = build(cfg, device)
    step = 0
    ckpt = out / "checkpoint.pt"
    if resume and ckpt.exists():
        state = torch.load(ckpt, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step = state["step"]
        torch.set_rng_state(state["rng"])
    (out / "config.yaml").write_text(yaml.safe_dump(json.loads(cfg.model_dump_json()), sort_keys=False))
    amp = tc.amp == "on" or (tc.amp == "auto" and device.type == "cuda")
    dtype = torch.bfloat16 if device.type == "cuda" and torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=amp and dtype == torch.float16 and device.type == "cuda")
    criterion = Criterion(cfg)
    log = open(out / "log.jsonl", "a")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=step, desc="train", unit="step", file=sys.stderr)
    model.train()
    t_last, s_last, last, acc = time.perf_counter(), step, {}, {}
    with stop_requests() as asked:
        while step < total:
            epoch = step // spe
            ds.epoch = epoch
            loader = torch.utils.data.DataLoader(ds, batch_size=tc.batch, shuffle=True, collate_fn=collate,
                                                 num_workers=cfg.data.workers, drop_last=drop_last,
                                                 worker_init_fn=_leave_signals_to_parent,
                                                 generator=torch.Generator().manual_seed(cfg.seed * 100003 + epoch))
            for k, batch in enumerate(loader):
                if k < step - epoch * spe:  # resumed in the middle of an epoch: skip what was done
                    continue
                if step >= total:
                    break
                lr = lr_at(step, total, warmup, tc.lr, tc.min_lr)
                for g in opt.param_groups:
                    g["lr"] = lr
                batch = to_device(batch, device)
                with torch.autocast(device.type, dtype=dtype, enabled=amp):
                    outputs = model(batch["xyz"], batch["features"], refine_all=True)
                loss, terms = criterion(model, outputs, batch)
                opt.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.unscale_(opt)
                torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
                scaler.step(opt)
                scaler.update()
                step += 1
                last = terms
                for name, v in terms.items():
                    acc[name] = acc.get(name, 0.0) + v
                if step % tc.log_every == 0 or step == total:
                    now = time.perf_counter()
                    n = step - s_last
                    mean = {name: v / n for name, v in acc.items()}
                    log.write(json.dumps({"step": step, "epoch": epoch, "lr": lr, "steps_per_s": n / max(now - t_last, 1e-9),
                                          **mean}) + "\n")
                    log.flush()
                    t_last, s_last, acc = now, step, {}
                if bar:
                    bar.set_postfix(loss=f"{terms['total']:.3f}", refresh=False)
                    bar.update(1)
                if step % tc.checkpoint_every == 0 or step == total or asked:
                    save_checkpoint(ckpt, model=model.state_dict(), optimizer=opt.state_dict(), step=step,
                                    config=json.loads(cfg.model_dump_json()), rng=torch.get_rng_state())
                if asked:
                    log.close()
                    raise TrainingStopped(asked[0], step, ckpt)
    if bar:
        bar.close()
    log.close()
    return {"steps": step, "last": last, "checkpoint": str(ckpt)}


def load_model(checkpoint: str | Path, device=None) -> tuple[PartDetector, Config]:
    state = torch.load(checkpoint, map_location=device or "cpu", weights_only=False)
    cfg = Config.model_validate(state["config"])
    model = PartDetector(cfg.model)
    model.load_state_dict(state["model"])
    return model.to(device or "cpu").eval(), cfg
