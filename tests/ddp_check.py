"""Gradients of one training step, three ways, for tests/test_protocol.py.

    python tests/ddp_check.py DATA OUT

- ``single``: one process, the 4 frames as one batch (batch norm in training mode);
- ``ddp``: two gloo processes (torch.multiprocessing), 2 frames each, through
  ``Processes.wrap`` (synced batch norm, DistributedDataParallel) and ``train.one_step``;
- ``accumulated``: one process, two micro-batches of 2 (``train.accumulate=2``), against the
  4-frame batch with batch norm in eval mode (its statistics are then the batch's own in neither).

Each writes OUT/<name>.pt: parameter name -> gradient. Dropout is off, the shape decoder
takes every point of a part's box, so nothing random differs between the ways, and all runs in
double precision: in float32 the rounding of a split batch's statistics moves the encoder's
max-pooling to other neighbours here and there, and the gradients by ~1%.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
OVERRIDES = ["model.enc_dropout=0", "model.dec_dropout=0", "model.mlp_dropout=0", "data.points=512",
             "data.shape_points=512", "train.grad_clip=1e9", "train.split=trainval", "train.frames=4"]


def setup(data: str, extra=()):
    from refmodel.config import load_ref_config
    from refmodel.criterion import Criterion
    from refmodel.data import FrameDataset, collate
    from refmodel.model import PartDetector
    from refmodel.train import DetectorStep, Task

    cfg = load_ref_config(REPO / "configs" / "model" / "cpu-tiny.yaml", OVERRIDES + list(extra))
    ds = FrameDataset(data, "trainval", cfg, train=True, frames=4)
    torch.manual_seed(0)
    model = PartDetector(cfg.model).double()
    crit = Criterion(cfg)
    task = Task(model, DetectorStep(model, crit), ds, collate, lambda b: crit.counts(b["targets"], cfg.model.queries),
                cfg.train, "model")
    return cfg, ds, task


def double(batch: dict) -> dict:
    def cast(v):
        return v.double() if torch.is_tensor(v) and v.is_floating_point() else v

    out = {k: cast(v) for k, v in batch.items() if k != "targets"}
    out["targets"] = [{k: cast(v) for k, v in t.items()} for t in batch["targets"]]
    return out


def gradients(task, micro, procs, step_module, eval_bn=False) -> dict:
    from refmodel.train import Stepper, one_step

    opt = torch.optim.SGD(task.model.parameters(), lr=0.0)
    task.model.train()
    if eval_bn:
        for m in task.model.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()
    stepper = Stepper(step_module, opt, torch.amp.GradScaler("cuda", enabled=False), procs, False, torch.float32)
    one_step(task, stepper, [double(b) for b in micro], 0.0)
    return {n: p.grad.clone() for n, p in task.model.named_parameters() if p.grad is not None}


def _rank(rank: int, data: str, out: str) -> None:
    from refmodel.data import collate
    from refmodel.distributed import Processes

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=os.environ.get("DDP_PORT", "29517"), RANK=str(rank),
                      WORLD_SIZE="2", LOCAL_RANK=str(rank))
    cfg, ds, task = setup(data)
    procs = Processes.from_env(torch.device("cpu"))
    frames = [ds[i] for i in range(4)][rank::2]  # the interleaved share of train.epoch_share
    grads = gradients(task, [collate(frames)], procs, procs.wrap(task.step))
    if rank == 0:
        torch.save(grads, Path(out) / "ddp.pt")
    procs.close()


def main(data: str, out: str) -> None:
    from refmodel.data import collate
    from refmodel.distributed import Processes

    one = Processes()
    cfg, ds, task = setup(data)
    torch.save(gradients(task, [collate([ds[i] for i in range(4)])], one, task.step), Path(out) / "single.pt")
    cfg, ds, task = setup(data)
    torch.save(gradients(task, [collate([ds[i] for i in range(4)])], one, task.step, eval_bn=True),
               Path(out) / "single-eval.pt")
    cfg, ds, task = setup(data, ["train.accumulate=2"])
    torch.save(gradients(task, [collate([ds[0], ds[1]]), collate([ds[2], ds[3]])], one, task.step, eval_bn=True),
               Path(out) / "accumulated.pt")
    torch.multiprocessing.spawn(_rank, args=(data, out), nprocs=2)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
