"""Data parallelism under ``torchrun``: one process per GPU (or CPU process, gloo), synced batch norm.

``torchrun --nproc-per-node N -m refmodel train ...`` sets RANK, WORLD_SIZE and LOCAL_RANK;
``Processes.from_env`` joins the group (NCCL on GPUs, gloo on CPUs) and gives the process its
device. A plain ``refmodel train`` is one process of a world of one. Batch norm is synchronized
over the processes, so N processes with batch b compute what one process computes with batch
N x b: torch's SyncBatchNorm on GPUs, ``SyncedBatchNorm`` (all-reduced sums) elsewhere, since
torch's runs on GPUs only.
"""
from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass
class Processes:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls, device: torch.device) -> "Processes":
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls(0, 1, device)
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
        return cls(dist.get_rank(), dist.get_world_size(), device)

    def sum(self, values: torch.Tensor) -> torch.Tensor:
        """``values`` summed over the processes (no gradient)."""
        if self.world > 1:
            values = values.clone()
            dist.all_reduce(values)
        return values

    def wrap(self, module: nn.Module) -> nn.Module:
        """``module`` for data-parallel training: batch norm synced, gradients averaged."""
        if self.world <= 1:
            return module
        if self.device.type == "cuda":
            module = nn.SyncBatchNorm.convert_sync_batchnorm(module)
        else:
            module = SyncedBatchNorm.convert(module)
        ids = [self.device.index] if self.device.type == "cuda" else None
        warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")  # 1x1 convs
        return nn.parallel.DistributedDataParallel(module, device_ids=ids, find_unused_parameters=True)

    def close(self) -> None:
        """Leave the group together (a process that leaves while another still writes its
        checkpoint leaves that one waiting in the group's shutdown). After the barrier, a pause
        that lets go of the GIL: a gloo worker thread takes it to drop the barrier's work, and the
        group's destructor joins those threads holding it. Without the pause, a rank can deadlock
        there for good (seen in CI: the main thread in std::thread::join, a pt_gloo_runloop
        thread in PyEval_AcquireThread)."""
        if self.world > 1 and dist.is_initialized():
            dist.barrier()
            time.sleep(0.2)
            dist.destroy_process_group()


class _AllReduce(torch.autograd.Function):
    """A sum over the processes whose gradient is the sum of the processes' gradients."""

    @staticmethod
    def forward(ctx, x):
        x = x.clone()
        dist.all_reduce(x)
        return x

    @staticmethod
    def backward(ctx, grad):
        grad = grad.clone()
        dist.all_reduce(grad)
        return grad


def all_reduce(x: torch.Tensor) -> torch.Tensor:
    return _AllReduce.apply(x)


class SyncedBatchNorm(nn.modules.batchnorm._BatchNorm):
    """Batch norm whose training statistics are those of the whole batch over all processes:
    per-channel sums and counts, then squared deviations from the mean, all-reduced (with
    their gradient)."""

    def _check_input_dim(self, x):
        if x.dim() < 2:
            raise ValueError(f"expected at least 2D input, got {x.dim()}D")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        dims = [0] + list(range(2, x.dim()))
        C = x.shape[1]
        shape = [1, C] + [1] * (x.dim() - 2)
        x64 = x.double()  # in double: the statistics of the split batch round as the whole batch's
        count = torch.tensor([x.numel() / C], dtype=torch.float64, device=x.device)
        sums = all_reduce(torch.cat([x64.sum(dims), count]))  # two passes, as BatchNorm: the mean, then
        n = sums[-1]
        mean = sums[:C] / n
        var = all_reduce((x64 - mean.view(shape)).square().sum(dims)) / n  # the spread about it
        with torch.no_grad():
            m = self.momentum
            self.running_mean.mul_(1 - m).add_(m * mean.detach())
            self.running_var.mul_(1 - m).add_(m * var.detach() * n / (n - 1).clamp_min(1))
            self.num_batches_tracked += 1
        mean, var = mean.to(x.dtype), var.to(x.dtype)
        y = (x - mean.view(shape)) * torch.rsqrt(var.view(shape) + self.eps)
        return y * self.weight.view(shape) + self.bias.view(shape) if self.affine else y

    @classmethod
    def convert(cls, module: nn.Module) -> nn.Module:
        """Every batch norm of ``module`` replaced by a synced one with the same state."""
        if isinstance(module, nn.modules.batchnorm._BatchNorm) and not isinstance(module, cls):
            new = cls(module.num_features, module.eps, module.momentum, module.affine, module.track_running_stats)
            new.load_state_dict(module.state_dict())
            return new
        for name, child in module.named_children():
            setattr(module, name, cls.convert(child))
        return module
