"""The stages of scripts/gpu_train_check.sh: the reference model on one GPU, measured.

    python scripts/train_check.py STAGE --data DIR --out OUT [--tiny] [--device cuda|cpu]

Stages (each writes OUT/<stage>.json and prints one summary line):
  device    the GPU (name, memory) and torch
  speed     configs/model/paper.yaml with mixed precision: seconds per step at batch 26, then
            doubling the batch until it does not fit, and the peak GPU memory of each
  loss      a few hundred steps at batch 26 on DIR's frames: the loss at the start and the end
  project   the paper's 500 epochs over 188,726 trainval frames at its batch of 52 (on one GPU:
            batch 26, accumulate 2) from the speed stage's seconds per step: on 1 GPU, and on 8
            through torchrun if the step time stayed what one GPU measured (an upper bound on
            the speed-up; inter-GPU traffic is not measured here)

It needs PyTorch, numpy, scipy, pyyaml, pillow and tqdm (the GPU image has them), and roma,
pydantic and OpenEXR, which the shell script installs from the wheels it carries. ``--tiny``
runs every stage at cpu-tiny's sizes and a few steps (make test, on the CPU).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
PAPER_FRAMES, PAPER_EPOCHS, PAPER_BATCH = 188_726, 500, 52


def _config(tiny: bool, device: str, extra=()):
    from refmodel.config import load_ref_config

    name = "cpu-tiny" if tiny else "paper"
    return load_ref_config(REPO / "configs" / "model" / f"{name}.yaml",
                           [f"train.device={device}", "train.amp=" + ("off" if device == "cpu" else "on"),
                            "train.split=trainval", "data.workers=0" if tiny else "data.workers=8", *extra])


def stage_device(a) -> dict:
    import torch

    out = {"torch": torch.__version__, "cuda": torch.cuda.is_available()}
    if torch.cuda.is_available():
        p = torch.cuda.get_device_properties(0)
        out.update(name=p.name, memory_gib=p.total_memory / 2**30, bf16=torch.cuda.is_bf16_supported())
    out["line"] = (f"device {out.get('name', 'cpu')}, {out.get('memory_gib', 0):.0f} GiB, torch {out['torch']}")
    return out


def _synthetic_step_seconds(cfg, batch: int, steps: int) -> tuple[float, float]:
    """Seconds per training step (mixed precision as configured) on synthetic clouds of the
    config's size, and the peak GPU memory (GiB)."""
    import torch

    from benchmarks.model import synthetic_batch
    from refmodel.criterion import Criterion
    from refmodel.distributed import Processes
    from refmodel.model import PartDetector
    from refmodel.train import DetectorStep, Stepper, Task, build_optimizer, one_step, pick_device

    device = pick_device(cfg.train.device)
    torch.manual_seed(0)
    model, crit = PartDetector(cfg.model), Criterion(cfg)
    task = Task(model, DetectorStep(model, crit), None, None, lambda b: crit.counts(b["targets"], cfg.model.queries),
                cfg.train.model_copy(update={"batch": batch}), "model")
    procs = Processes(device=device)
    stepper = Stepper.build(task, build_optimizer(model.to(device), cfg.train), procs)
    b = synthetic_batch(cfg, batch)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    one_step(task, stepper, [b], 1e-4)  # warm-up
    _sync(device)
    t = time.perf_counter()
    for _ in range(steps):
        one_step(task, stepper, [b], 1e-4)
    _sync(device)
    peak = torch.cuda.max_memory_allocated() / 2**30 if device.type == "cuda" else 0.0
    return (time.perf_counter() - t) / steps, peak


def _sync(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize()


def stage_speed(a) -> dict:
    import torch

    cfg = _config(a.tiny, a.device)
    rows, batch = [], 2 if a.tiny else 26
    steps = 1 if a.tiny else 5
    while batch <= (2 if a.tiny else 26 * 16):
        try:
            s, peak = _synthetic_step_seconds(cfg, batch, steps)
        except torch.cuda.OutOfMemoryError:
            break
        rows.append({"batch": batch, "seconds_per_step": s, "frames_per_second": batch / s, "peak_gib": peak})
        batch *= 2
        if a.device == "cuda":
            torch.cuda.empty_cache()
    best = max(rows, key=lambda r: r["batch"])
    line = "speed " + "; ".join(f"batch {r['batch']}: {r['seconds_per_step']:.3f} s/step, {r['peak_gib']:.1f} GiB"
                                for r in rows) + f" (largest that fits: {best['batch']})"
    return {"rows": rows, "line": line}


def stage_loss(a) -> dict:
    from refmodel.train import train

    steps = 3 if a.tiny else 300
    cfg = _config(a.tiny, a.device, [f"train.max_steps={steps}", "train.log_every=" + ("1" if a.tiny else "20"),
                                     "train.batch=" + ("2" if a.tiny else "26"), "train.checkpoint_every=100000"])
    import tempfile

    with tempfile.TemporaryDirectory() as run:  # the checkpoint stays off OUT (a lent machine returns 8 files)
        train(cfg, a.data, Path(run), progress=False)
        rows = [json.loads(x) for x in (Path(run) / "log.jsonl").read_text().splitlines()]
    first, last = rows[0]["total"], rows[-1]["total"]
    return {"steps": steps, "first": first, "last": last, "falls": last < first,
            "seconds_per_step": 1 / (sum(r["steps_per_s"] for r in rows[1:] or rows) / len(rows[1:] or rows)),
            "line": f"loss {first:.2f} -> {last:.2f} over {steps} steps of batch {cfg.train.batch} "
                    f"({'falls' if last < first else 'DOES NOT FALL'})"}


def stage_project(a) -> dict:
    speed = json.loads((Path(a.out) / "speed.json").read_text())["rows"]
    by = {r["batch"]: r for r in speed}
    per_frame = by[max(by)]["seconds_per_step"] / max(by)  # the throughput of the largest batch measured
    step26 = by.get(26 if not a.tiny else min(by), speed[0])["seconds_per_step"]
    steps = PAPER_EPOCHS * PAPER_FRAMES / PAPER_BATCH
    one_gpu = steps * 2 * step26 / 3600  # batch 26 x accumulate 2 a step
    return {"paper_steps": steps, "hours_1_gpu_batch26x2": one_gpu, "hours_1_gpu_largest_batch":
            PAPER_EPOCHS * PAPER_FRAMES * per_frame / 3600, "hours_8_gpus": one_gpu / 8,
            "line": f"project the paper's 500 epochs over 188,726 frames (batch 52): {one_gpu:.0f} h on 1 GPU "
                    f"(26 x 2 accumulated), {PAPER_EPOCHS * PAPER_FRAMES * per_frame / 3600:.0f} h at the largest batch "
                    f"that fits, {one_gpu / 8:.0f} h on 8 GPUs through torchrun at the same step time (an upper bound "
                    "on the speed-up)"}


STAGES = {"device": stage_device, "speed": stage_speed, "loss": stage_loss, "project": stage_project}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("stage", choices=list(STAGES))
    p.add_argument("--data", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--tiny", action="store_true")
    p.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    a = p.parse_args(argv)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    result = STAGES[a.stage](a)
    (Path(a.out) / f"{a.stage}.json").write_text(json.dumps(result, indent=1))
    print(f"[train-check] {result['line']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
