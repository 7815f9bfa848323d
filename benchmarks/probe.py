"""``python -m benchmarks probe``: what a trained detector's features know, apart from its heads.

Linear probes (ridge regressions) from each query's feature -- the decoder's last layer, and the
encoder's at the query's point -- to two things the heads should read there: the front of the
part whose box holds the query (its box's +z, scored about the part's up axis: the yaw) and its
object's category. Fitted on the first frames of one split, scored on the first frames of
another, each against the constant that knows nothing (the fitted queries' mean front, their
commonest category). A probe no better than its constant on the scored frames: the features carry
nothing of it that transfers there; better on the fitted frames alone: memorized.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from .boxes import flat_angles

RIDGE = 1.0  # on standardized features: a probe that cannot memorize by a few large weights


def query_samples(model, cfg, data: str, split: str, frames: int) -> dict:
    """For every query whose point lies in a non-ignored part's box (grown by 20%): its decoder and
    encoder features, the part's front and up axes and its category index (ground-truth mask)."""
    import torch

    from refmodel.boxes import to_box_frame
    from refmodel.data import FrameDataset, collate

    ds = FrameDataset(data, split, cfg, train=False, frames=frames)
    rows = {"decoder": [], "encoder": [], "front": [], "up": [], "category": []}
    with torch.no_grad():
        for i in range(len(ds)):
            b = collate([ds[i]])
            enc = model.encode(b["xyz"], b["features"])
            q_idx, q_xyz, feats = model.query_features(enc, cfg.infer.queries)
            dec, encf, t = feats[-1][0], enc["features"][0][q_idx[0]], b["targets"][0]
            for j in np.nonzero(~t["ignore"].numpy())[0]:
                R = t["rotation"][j]
                local = to_box_frame(q_xyz, t["center"][j][None], R[None], 1.2 * t["size"][j][None])[0]
                inside = local.abs().amax(-1) <= 0.5
                n = int(inside.sum())
                rows["decoder"].append(dec[inside].numpy())
                rows["encoder"].append(encf[inside].numpy())
                rows["front"].append(np.tile(R[:, 2].numpy(), (n, 1)))
                rows["up"].append(np.tile(R[:, 1].numpy(), (n, 1)))
                rows["category"].append(np.full(n, int(t["category"][j])))
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in rows.items()}  # none: main says so


def ridge(X: np.ndarray, Y: np.ndarray):
    """The ridge map fitted on (X, Y), as a function of new features."""
    mu, sd = X.mean(0), X.std(0) + 1e-6
    A = np.c_[(X - mu) / sd, np.ones(len(X))]
    W = np.linalg.solve(A.T @ A + RIDGE * np.eye(A.shape[1]), A.T @ Y)
    return lambda Z: np.c_[(Z - mu) / sd, np.ones(len(Z))] @ W


def probe_lines(fit: dict, scored: dict, categories: int) -> list[str]:
    """The constant and the two probes, on the scored queries (the fitted ones in brackets)."""
    def yaw(s, pred):
        return f"{np.median(flat_angles(pred, s['front'], s['up'])):.0f}"

    def named(s, pred):
        return f"{np.mean(pred == s['category']):.0%}"

    mean_front = fit["front"].mean(0)
    commonest = np.bincount(fit["category"], minlength=categories).argmax()
    front = [f"constant {yaw(scored, np.tile(mean_front, (len(scored['front']), 1)))} "
             f"({yaw(fit, np.tile(mean_front, (len(fit['front']), 1)))})"]
    category = [f"commonest {named(scored, np.full(len(scored['category']), commonest))} "
                f"({named(fit, np.full(len(fit['category']), commonest))})"]
    onehot = np.eye(categories)[fit["category"]]
    for name in ("decoder", "encoder"):
        to_front, to_category = ridge(fit[name], fit["front"]), ridge(fit[name], onehot)
        front.append(f"{name} feature {yaw(scored, to_front(scored[name]))} ({yaw(fit, to_front(fit[name]))})")
        category.append(f"{name} feature {named(scored, to_category(scored[name]).argmax(1))} "
                        f"({named(fit, to_category(fit[name]).argmax(1))})")
    return ["front, median yaw error in degrees, scored (fitted): " + "; ".join(front),
            "category, accuracy, scored (fitted): " + "; ".join(category)]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a refmodel train run's checkpoint.pt")
    p.add_argument("--data", required=True)
    p.add_argument("--fit-split", default="train", help="the frames the probes are fitted on")
    p.add_argument("--fit-frames", type=int, default=200)
    p.add_argument("--split", default="test", help="the frames they are scored on")
    p.add_argument("--frames", type=int, default=60)
    a = p.parse_args(argv)
    from refmodel.config import CATEGORIES, ConfigError, with_overrides
    from refmodel.data import DataError
    from refmodel.train import CheckpointError, load_detector

    t = time.perf_counter()
    try:
        model, cfg = load_detector(a.checkpoint)
        cfg = with_overrides(cfg, ["data.mask=gt"])
        fit = query_samples(model, cfg, a.data, a.fit_split, a.fit_frames)
        scored = query_samples(model, cfg, a.data, a.split, a.frames)
    except (CheckpointError, DataError, ConfigError) as e:
        print(f"benchmarks probe: {e}")
        return 2
    if not len(fit["front"]) or not len(scored["front"]):
        print(f"benchmarks probe: no query lies in a part's box in {a.fit_split if not len(fit['front']) else a.split}")
        return 2
    print(f"probes fitted on {len(fit['front'])} queries inside parts of {a.fit_split}'s first {a.fit_frames} frames, "
          f"scored on {len(scored['front'])} of {a.split}'s first {a.frames} (ground-truth mask) in "
          f"{time.perf_counter() - t:.0f} s")
    print("\n".join(probe_lines(fit, scored, len(CATEGORIES))))
    return 0
