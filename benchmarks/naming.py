"""``python -m benchmarks naming``: do a dataset's frames teach object categories that transfer?

The detector's category head names one category at the CPU budgets (docs/FITNESS.md), so this
asks the frames instead of the detector: the segmentation model's network (refmodel/segment.py,
the config's ``segment`` widths) with one output per category and one for the background,
trained by per-pixel cross-entropy on one split's frames (horizontal flips its only
augmentation), then asked to name the ground-truth object pixels of other splits. It prints, per
split, the share of object pixels named right and of objects (a frame's instances of one
category) named right by their pixels' majority, each beside the commonest category's share: a
namer no better than the commonest on unseen models says the frames' categories do not transfer
at this budget, whatever the detector. ``--depth-only`` blanks the colour (a namer that reads
shape alone).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def labelled_frames(data: str, split: str, frames: int | None, cfg, depth_only: bool):
    """(network inputs (N, 4, h, w), per-pixel labels (N, h, w): 0 background, 1 + category index)."""
    import torch
    from torch.nn import functional as F

    from refmodel.config import CATEGORIES
    from refmodel.frames import load_frame_as, open_split
    from refmodel.segment import network_input

    ds, refs = open_split(data, split, frames)
    X, Y = [], []
    for ref in refs:
        f = load_frame_as(ds, ref, cfg)  # a damaged frame is one DataError line; data.depth chooses the depth
        x = network_input(f.rgb, f.depth, cfg.segment)
        if depth_only:
            x[:3] = 0
        label = np.zeros(f.instance.shape, np.int64)
        for ins in f.instances:
            label[f.instance == ins.id] = 1 + CATEGORIES.index(ins.category)
        small = F.interpolate(torch.from_numpy(label)[None, None].float(), size=x.shape[1:], mode="nearest")
        X.append(x)
        Y.append(small[0, 0].long().numpy())
    return np.stack(X), np.stack(Y)


def train_namer(X: np.ndarray, Y: np.ndarray, cfg, steps: int, seed: int, progress: bool):
    import torch
    from torch import nn
    from torch.nn import functional as F
    from tqdm import tqdm

    from refmodel.config import CATEGORIES
    from refmodel.segment import DeepLabV3Plus

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    sc = cfg.segment
    model = DeepLabV3Plus(sc)
    model.head = nn.Conv2d(sc.decoder_channels, 1 + len(CATEGORIES), 1)  # background and each category
    opt = torch.optim.AdamW(model.parameters(), lr=sc.train.lr, weight_decay=sc.train.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, sc.train.lr, total_steps=steps, pct_start=0.05)
    batch = min(sc.train.batch, len(X))
    for _ in tqdm(range(steps), desc="naming", unit="step", disable=not progress, file=sys.stderr):
        idx = rng.choice(len(X), batch, replace=False)
        x, y = torch.from_numpy(X[idx]), torch.from_numpy(Y[idx])
        if rng.random() < 0.5:
            x, y = x.flip(-1), y.flip(-1)
        loss = F.cross_entropy(model(x), y)
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), sc.train.grad_clip)
        opt.step()
        sched.step()
    return model.eval()


def naming_scores(model, X: np.ndarray, Y: np.ndarray) -> dict:
    """Object pixels and objects named right, and the commonest category's share of each."""
    import torch

    with torch.no_grad():
        logits = torch.cat([model(torch.from_numpy(X[i:i + 8])) for i in range(0, len(X), 8)])
    named = logits[:, 1:].argmax(1).numpy() + 1  # a category for every pixel: naming apart from finding
    obj = Y > 0
    right = total = 0
    objects = np.zeros(Y.max() + 1 if len(Y) else 1, int)
    for f in range(len(Y)):
        for c in np.unique(Y[f][obj[f]]):
            m = Y[f] == c
            total += 1
            right += int(np.bincount(named[f][m], minlength=c + 1).argmax() == c)
            objects[c] += 1
    pixels = np.bincount(Y[obj])
    return {"pixels": float((named[obj] == Y[obj]).mean()) if obj.any() else float("nan"),
            "pixels_commonest": float(pixels.max() / pixels.sum()) if obj.any() else float("nan"),
            "objects": right / max(total, 1), "objects_commonest": float(objects.max() / max(total, 1)), "count": total}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks naming", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True)
    p.add_argument("--config", default="configs/model/cpu-small.yaml", help="a model config: its segment widths")
    p.add_argument("--train-split", default="train", help="a split, list name or list file the namer learns from")
    p.add_argument("--train-frames", type=int, default=None, help="its first N frames (default: all)")
    p.add_argument("--splits", nargs="+", default=["val", "test"], help="the splits it names (first --frames each)")
    p.add_argument("--score-data", default=None, help="the dataset whose --splits are named (default --data): "
                   "e.g. a wider test split generated on its own")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--steps", type=int, default=3000, help="steps of the config's segment batch (8: 6 minutes here)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--depth-only", action="store_true", help="blank the colour: a namer of shapes alone")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="the config changed, e.g. segment.image_scale=1")
    a = p.parse_args(argv)
    from refmodel.config import ConfigError, load_ref_config
    from refmodel.frames import DataError

    t = time.perf_counter()
    try:
        cfg = load_ref_config(a.config, a.overrides)
        X, Y = labelled_frames(a.data, a.train_split, a.train_frames, cfg, a.depth_only)
        scored = {s: labelled_frames(a.score_data or a.data, s, a.frames, cfg, a.depth_only) for s in a.splits}
    except (DataError, ConfigError) as e:
        print(f"benchmarks naming: {e}")
        return 2
    model = train_namer(X, Y, cfg, a.steps, a.seed, not a.no_progress)
    seen = min(len(X), a.frames)
    rows = [(f"{a.train_split} (its first {seen}, learnt)", naming_scores(model, X[:seen], Y[:seen]))]
    where = f" of {a.score_data}" if a.score_data else ""
    rows += [(s + where, naming_scores(model, *scored[s])) for s in a.splits]
    print(f"namer of {len(X)} frames of {a.train_split}, {a.steps} steps{', depth alone' if a.depth_only else ''}, "
          f"in {time.perf_counter() - t:.0f} s; named right, percent (the commonest category's share):")
    for name, r in rows:
        print(f"  {name}: object pixels {100 * r['pixels']:.1f} ({100 * r['pixels_commonest']:.1f}); "
              f"{r['count']} objects by their pixels' majority {100 * r['objects']:.1f} ({100 * r['objects_commonest']:.1f})")
    return 0
