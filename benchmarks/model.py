"""The reference model's costs: seconds per training step and peak memory, parameter counts,
where a step's time goes (by stage), the split between waiting for data and the model on real
frames, what decoding a part's mesh grid costs in predict's CPU chunks and in a GPU's, seconds per
frame for predict (with and without query oversampling + part fusion) and eval.

    python -m benchmarks model [--data DIR] [--configs cpu-tiny paper] [--batches 1 4] [--steps 3]
                               [--profile cpu-small] [--loader-config cpu-small]

Training steps run on synthetic clouds of the config's size with a frame's worth of parts, so
no dataset is needed for them; the stage profile (torch's profiler over the model's own
labels: FPS, ball query, encoder attention, decoder, heads, refiner, matcher, shape decoder,
and the backward pass) too. The data/model split trains ``--loader-config`` for a few steps on
``--data`` with its ``data.workers`` loader processes and reads log.jsonl's ``data_s`` and
``model_s``; predict and eval use ``--data`` (default data/default, if there) with a freshly
initialized cpu-tiny model (costs, not accuracy).
"""
from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

from datagen.cli.args import at_least
from datagen.io import is_dataset

REPO = Path(__file__).resolve().parents[1]


def _targets(batch: int, parts: int, occ: int, rng):
    import torch

    from refmodel.boxes import corners, rotation_from_6d

    out = []
    for _ in range(batch):
        c = torch.randn(parts, 3, generator=rng) * 0.5
        R = rotation_from_6d(torch.randn(parts, 6, generator=rng))
        s = torch.rand(parts, 3, generator=rng) * 0.5 + 0.1
        out.append({"center": c, "rotation": R, "size": s, "corners": corners(c, R, s),
                    "type": torch.randint(0, 3, (parts,), generator=rng), "axis": torch.nn.functional.normalize(
                        torch.randn(parts, 3, generator=rng), dim=-1), "origin": c.clone(),
                    "state": torch.rand(parts, generator=rng), "state_max": torch.rand(parts, generator=rng) + 1,
                    "category": torch.randint(0, 10, (parts,), generator=rng),
                    "instance": torch.randint(1, 3, (parts,), generator=rng), "ignore": torch.zeros(parts, dtype=torch.bool),
                    "occ_points": torch.rand(parts, occ, 3, generator=rng) - 0.5,
                    "occ": (torch.rand(parts, occ, generator=rng) > 0.5).float(), "has_occ": torch.ones(parts, dtype=torch.bool)})
    return out


def synthetic_batch(cfg, batch: int, parts: int = 6) -> dict:
    """A batch of random clouds of ``cfg``'s size (its points and feature channels) with ``parts``
    random targets a frame, the same for every call (a generator seeded 0): what step timings run on."""
    import torch

    rng = torch.Generator().manual_seed(0)
    n = cfg.data.points
    return {"xyz": torch.randn(batch, n, 3, generator=rng),
            "features": torch.rand(batch, n, cfg.model.in_features, generator=rng) - 0.5,
            "targets": _targets(batch, parts, cfg.data.occupancy_points, rng)}


def training_step(cfg, batch: int, parts: int = 6):
    """One training step of ``cfg``'s detector on a synthetic batch, as a callable (the model,
    optimizer and batch made once), and the model."""
    import torch

    from refmodel.criterion import Criterion
    from refmodel.model import PartDetector

    torch.manual_seed(0)
    model = PartDetector(cfg.model)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    crit = Criterion(cfg)
    b = synthetic_batch(cfg, batch, parts)

    def step():
        loss, _ = crit(model, model(b["xyz"], b["features"], refine_all=True), b)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return step, model


def step_cost(name: str, batch: int, steps: int, parts: int = 6) -> dict:
    from refmodel.config import load_ref_config
    from refmodel.model import parameter_counts

    step, model = training_step(load_ref_config(REPO / "configs" / "model" / f"{name}.yaml"), batch, parts)
    times = []
    for k in range(steps + 1):
        t = time.perf_counter()
        step()
        if k:  # the first step warms up allocators
            times.append(time.perf_counter() - t)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    counts = parameter_counts(model)
    return {"config": name, "batch": batch, "seconds_per_step": sum(times) / len(times), "peak_rss_mb": peak,
            "parameters": counts}


STAGES = ("fps", "ball query", "encoder attention", "decoder layers", "heads", "refiner", "matcher", "shape decoder",
          "backward")


def stage_profile(name: str, batch: int, steps: int = 2, parts: int = 6) -> tuple[dict[str, float], float]:
    """Seconds per step in each labelled stage (inclusive CPU time of the profiler's scopes; a stage
    the profiler never saw is left out) and the whole step, on synthetic clouds."""
    import torch
    from torch.profiler import ProfilerActivity, profile, record_function

    from refmodel.config import load_ref_config
    from refmodel.criterion import Criterion
    from refmodel.model import PartDetector

    cfg = load_ref_config(REPO / "configs" / "model" / f"{name}.yaml")
    torch.manual_seed(0)
    model, crit = PartDetector(cfg.model), Criterion(cfg)
    b = synthetic_batch(cfg, batch, parts)

    def step():
        loss, _ = crit(model, model(b["xyz"], b["features"], refine_all=True), b)
        with record_function("backward"):
            loss.backward()

    step()  # warm-up
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        t = time.perf_counter()
        for _ in range(steps):
            step()
        total = (time.perf_counter() - t) / steps
    by = {e.key: e.cpu_time_total / 1e6 / steps for e in prof.key_averages() if e.key in STAGES}
    return {k: by[k] for k in STAGES if k in by}, total


def loader_split(name: str, data: Path, steps: int) -> dict:
    """Train ``name`` for a few steps on real frames; the mean seconds per step waiting for data
    and in the model, from log.jsonl (the first line, with the loader's start, left out)."""
    import json

    from refmodel.config import load_ref_config
    from refmodel.train import train

    cfg = load_ref_config(REPO / "configs" / "model" / f"{name}.yaml",
                          [f"train.max_steps={steps}", "train.log_every=1", "train.split=trainval"])
    with tempfile.TemporaryDirectory() as tmp:
        train(cfg, data, Path(tmp), progress=False)
        rows = [json.loads(x) for x in (Path(tmp) / "log.jsonl").read_text().splitlines()][1:]
    data_s = sum(r["data_s"] for r in rows) / len(rows)
    model_s = sum(r["model_s"] for r in rows) / len(rows)
    return {"workers": cfg.data.workers, "data_s": data_s, "model_s": model_s, "data_share": data_s / (data_s + model_s)}


def predict_cost(data: Path, frames: int) -> dict:
    from refmodel.config import load_ref_config
    from refmodel.evaluate import evaluate
    from refmodel.predict import PredictOptions, predict
    from refmodel.train import build, save_checkpoint

    cfg = load_ref_config(REPO / "configs" / "model" / "cpu-tiny.yaml")
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        model, opt = build(cfg, "cpu")
        ckpt = Path(tmp) / "checkpoint.pt"
        import json

        import torch

        save_checkpoint(ckpt, model=model.state_dict(), optimizer=opt.state_dict(), step=0,
                        config=json.loads(cfg.model_dump_json()), rng=torch.get_rng_state())
        for label, fusion in (("with QO + PF (N_Q = %d)" % cfg.infer.runs, None), ("without (one run, box NMS)", False)):
            r = predict(data, Path(tmp) / label[:4], PredictOptions(checkpoint=ckpt, fusion=fusion, frames=frames,
                                                                    progress=False, mask="gt"))
            out[label] = r["seconds_per_frame"]
        t = time.perf_counter()
        r = evaluate(data, Path(tmp) / "with", "test", frames=frames, progress=False)
        out["eval"] = (time.perf_counter() - t) / r["frames"]
    return out


def decode_cost(name: str, repeats: int = 7) -> dict:
    """Median milliseconds to decode one part's occupancy grid (``infer.mesh_resolution`` cubed, a freshly
    initialized shape decoder of config ``name``) in predict's CPU chunks and in a GPU's, and
    whether the logits are the same bits."""
    import numpy as np
    import torch

    from refmodel.config import load_ref_config
    from refmodel.inference import DECODE_CHUNK_CPU, DECODE_CHUNK_GPU, decode_grid
    from refmodel.shape import ShapeDecoder

    cfg = load_ref_config(REPO / "configs" / "model" / f"{name}.yaml")
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    dec = ShapeDecoder(cfg.model).eval()
    query = torch.rand(cfg.infer.mesh_resolution ** 3, 3, generator=g) - 0.5
    h = torch.randn(1, cfg.model.shape_dim, generator=g)
    out = {"points": len(query)}
    with torch.no_grad():
        planes = dec.encode(torch.rand(1, cfg.data.shape_points, 3, generator=g) - 0.5,
                            torch.ones(1, cfg.data.shape_points, dtype=torch.bool))
        logits, ms = {}, {DECODE_CHUNK_CPU: [], DECODE_CHUNK_GPU: []}
        for k in range(repeats + 1):  # timed alternately (the machine's load drifts); the first round warms up
            for chunk in ms:
                t = time.perf_counter()
                logits[chunk] = decode_grid(dec, planes, query, h, chunk)
                if k:
                    ms[chunk].append((time.perf_counter() - t) * 1e3)
    out.update({chunk: float(np.median(v)) for chunk, v in ms.items()})
    out["same"] = torch.equal(logits[DECODE_CHUNK_CPU], logits[DECODE_CHUNK_GPU])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks model", description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", nargs="*", default=["cpu-tiny", "paper"])
    p.add_argument("--batches", nargs="*", type=at_least(1), default=[1, 4])
    p.add_argument("--steps", type=at_least(1), default=3)
    p.add_argument("--data", default=str(REPO / "data" / "default"))
    p.add_argument("--frames", type=at_least(1), default=3, help="predict/eval: test frames")
    p.add_argument("--profile", default="cpu-small", help="the config whose step is profiled by stage ('' skips)")
    p.add_argument("--profile-batch", type=at_least(1), default=4)
    p.add_argument("--loader-config", default="cpu-small", help="the config whose data/model split is measured")
    p.add_argument("--loader-steps", type=at_least(1), default=6)
    a = p.parse_args(argv)
    for name in {*a.configs, a.profile, a.loader_config} - {""}:
        if not (REPO / "configs" / "model" / f"{name}.yaml").is_file():
            p.error(f"no model config {name!r} (configs/model/{name}.yaml); choose from "
                    + ", ".join(sorted(f.stem for f in (REPO / "configs" / "model").glob("*.yaml"))))
    import torch

    print(f"[model] torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{'cuda: ' + torch.cuda.get_device_name() if torch.cuda.is_available() else 'CPU'}")
    rows = []
    for name in a.configs:
        for b in a.batches:
            r = step_cost(name, b, a.steps)
            rows.append(r)
            print(f"[model] {name:9s} batch {b}: {r['seconds_per_step']:.2f} s/step, peak resident {r['peak_rss_mb']:.0f} MB")
        counts = rows[-1]["parameters"]
        print(f"[model] {name} parameters: " + ", ".join(f"{k} {v / 1e6:.2f} M" for k, v in counts.items()))
    from refmodel.inference import DECODE_CHUNK_CPU as CPU
    from refmodel.inference import DECODE_CHUNK_GPU as GPU

    for name in a.configs:
        r = decode_cost(name)
        print(f"[model] {name} part mesh grid ({r['points']} points): {r[CPU]:.1f} ms in chunks of {CPU}, "
              f"{r[GPU]:.1f} ms in chunks of {GPU} (x{r[GPU] / r[CPU]:.2f}), "
              f"logits {'the same bits' if r['same'] else 'NOT the same'}")
    if a.profile:
        stages, total = stage_profile(a.profile, a.profile_batch)
        print(f"[model] {a.profile} batch {a.profile_batch}, one training step {total:.2f} s, by stage (inclusive): "
              + ", ".join(f"{k} {stages[k]:.4f} s" if k in stages else f"{k} not seen" for k in STAGES))
    if is_dataset(a.data):
        r = loader_split(a.loader_config, Path(a.data), a.loader_steps)
        print(f"[model] {a.loader_config} on {a.data}, {r['workers']} loader workers: data {r['data_s']:.3f} s + model "
              f"{r['model_s']:.2f} s a step, data share {100 * r['data_share']:.1f}%")
        for label, s in predict_cost(Path(a.data), a.frames).items():
            print(f"[model] {'eval' if label == 'eval' else 'predict ' + label}: {s:.2f} s/frame (cpu-tiny, {a.frames} test frames)")
    else:
        print(f"[model] {a.data} has no dataset: predict/eval left out (make dataset)")
    return 0
