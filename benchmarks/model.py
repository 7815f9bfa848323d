"""The reference model's costs: seconds per training step and peak memory, parameter counts,
seconds per frame for predict (with and without query oversampling + part fusion) and eval.

    python -m benchmarks model [--data DIR] [--configs cpu-tiny paper] [--batches 1 4] [--steps 3]

Training steps run on synthetic clouds of the config's size with a frame's worth of parts, so
no dataset is needed for them; predict and eval use ``--data`` (default data/default, if
there) with a freshly initialized cpu-tiny model (costs, not accuracy).
"""
from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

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


def step_cost(name: str, batch: int, steps: int, parts: int = 6) -> dict:
    import torch

    from refmodel.config import load_ref_config
    from refmodel.criterion import Criterion
    from refmodel.model import PartDetector, parameter_counts

    cfg = load_ref_config(REPO / "configs" / "model" / f"{name}.yaml")
    torch.manual_seed(0)
    model = PartDetector(cfg.model)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    crit = Criterion(cfg)
    rng = torch.Generator().manual_seed(0)
    n = cfg.data.points
    batch_data = {"xyz": torch.randn(batch, n, 3, generator=rng), "features": torch.rand(batch, n, 3, generator=rng) - 0.5,
                  "targets": _targets(batch, parts, cfg.data.occupancy_points, rng)}
    times = []
    for k in range(steps + 1):
        t = time.perf_counter()
        out = model(batch_data["xyz"], batch_data["features"], refine_all=True)
        loss, _ = crit(model, out, batch_data)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if k:  # the first step warms up allocators
            times.append(time.perf_counter() - t)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    counts = parameter_counts(model)
    return {"config": name, "batch": batch, "seconds_per_step": sum(times) / len(times), "peak_rss_mb": peak,
            "parameters": counts}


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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks model", description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", nargs="*", default=["cpu-tiny", "paper"])
    p.add_argument("--batches", nargs="*", type=int, default=[1, 4])
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--data", default=str(REPO / "data" / "default"))
    p.add_argument("--frames", type=int, default=3, help="predict/eval: test frames")
    a = p.parse_args(argv)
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
    if Path(a.data, "dataset.json").is_file():
        for label, s in predict_cost(Path(a.data), a.frames).items():
            print(f"[model] {'eval' if label == 'eval' else 'predict ' + label}: {s:.2f} s/frame (cpu-tiny, {a.frames} test frames)")
    else:
        print(f"[model] {a.data} has no dataset: predict/eval left out (make dataset)")
    return 0
