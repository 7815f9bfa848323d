"""``python -m benchmarks boxes``: where a trained detector's boxes fail, in a minute (no meshes).

Detects parts (query oversampling and fusion, as ``refmodel predict``) on the first frames of a
split, with the ground-truth mask (the detector alone) or none, and prints the class-agnostic
part AP at @25 and @50 under three distances -- the paper's, corners in order; corners up to the
box's 24 symmetries; the centre alone, over the part's diagonal -- each with the model's
objectness and with the boxes ranked by their true error (what a perfect objectness would give
the same boxes), and the sampling error of AP@50 over the split's scenes; then the rotation
error of the box nearest each part's centre: its angle, its up axis's, about which of the part's
own axes the large errors turn (y: the yaw), and whether the predicted fronts follow the part or
the camera; then how far a frame's raw queries differ from each other (queries that stayed alike
give one box a frame and an objectness that cannot rank it); then naming apart from finding: the
category of the query and of the fused part nearest each part; then grouping apart from both: how the
parts it found are put into instances, and how far apart their instance embeddings lie.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def detections(checkpoint: str, data: str, split: str, frames: int, mask: str, fusion: bool, overrides=()):
    """(predictions, ground truth, raw proposals with corners by frame) of the first ``frames`` of ``split``,
    the checkpoint's config with ``overrides`` (``infer.queries=64``) applied."""
    import torch

    from refmodel.config import with_overrides
    from refmodel.data import FrameDataset, collate
    from refmodel.evaluate import load_ground_truth
    from refmodel.inference import detect, to_camera
    from refmodel.kpf import part_corners
    from refmodel.predictions import frame_key
    from refmodel.train import load_detector

    model, cfg = load_detector(checkpoint)
    cfg = with_overrides(cfg, [*overrides, f"data.mask={mask}"])
    ds = FrameDataset(data, split, cfg, train=False, frames=frames)
    gts, _ = load_ground_truth(ds.ds, ds.refs)
    gen = torch.Generator().manual_seed(cfg.seed)
    preds, raws = [], {}
    for i in range(len(ds)):
        batch = collate([ds[i]])
        raw: list = []
        offset = batch["offset"][0].numpy()
        key = frame_key(ds.refs[i])
        parts = to_camera(detect(model, batch, cfg, gen, fusion, raw), offset)
        preds += [dict(p, frame=key, corners=part_corners(p)) for p in parts]
        raws[key] = [dict(p, corners=part_corners(p)) for p in to_camera(raw, offset)]
    return preds, gts, raws


def center_distance(p: dict, g: dict) -> float:
    return float(np.linalg.norm(p["center"] - g["center"]) / np.linalg.norm(g["size"]))


def ap_table(preds: list[dict], gts: dict) -> list[str]:
    from refmodel.metrics import agnostic_ap, mean_corner_distance, ranked_by_error, symmetric_corner_distance

    lines = ["class-agnostic part AP, percent: objectness / ranked by true error",
             f"{'distance':<34}{'@25':>16}{'@50':>16}"]
    for label, fn in (("corners in order (the paper's)", mean_corner_distance),
                      ("corners up to the box's symmetries", symmetric_corner_distance),
                      ("centre alone", center_distance)):
        ranked = ranked_by_error(preds, gts, fn, False)
        ap = lambda ps, t: 100 * agnostic_ap(ps, gts, fn, t, False)[0]  # noqa: E731
        cells = [f"{ap(preds, t):6.1f} / {ap(ranked, t):5.1f}" for t in (0.25, 0.5)]
        lines.append(f"{label:<34}" + "".join(f"{c:>16}" for c in cells))
    return lines


def rotation_lines(preds: list[dict], gts: dict) -> list[str]:
    """The rotation error of the predicted box nearest (by centre) each non-ignored part."""
    from scipy.spatial.transform import Rotation

    angles, ups, axes, facing, fronts = [], [], [], [], []
    for frame, parts in gts.items():
        mine = [p for p in preds if p["frame"] == frame]
        for g in (g for g in parts if not g["ignore"] and mine):
            p = min(mine, key=lambda p: np.linalg.norm(p["center"] - g["center"]))
            Rg = np.asarray(g["rotation"])
            M = Rg.T @ np.asarray(p["rotation"])  # the prediction in the part's frame
            v = Rotation.from_matrix(M).as_rotvec()
            angles.append(np.degrees(np.linalg.norm(v)))
            ups.append(np.degrees(np.arccos(np.clip(M[1, 1], -1, 1))))
            axes.append(np.abs(v) / max(np.linalg.norm(v), 1e-9))
            facing.append(Rg[:, 2] @ -np.asarray(g["center"]) > 0)  # its front (+z) towards the camera (the origin)
            fronts.append((Rg[:, 2], np.asarray(p["rotation"])[:, 2], -np.asarray(g["center"]), Rg[:, 1]))
    if not angles:
        return ["rotation: no part has a prediction in its frame"]
    a, u, front = np.array(angles), np.array(ups), np.array(facing)
    true, pred, cam, up = np.array(fronts).transpose(1, 0, 2)  # fronts (+z), the direction to the camera, up
    yaw, true_cam, pred_cam = flat_angles(pred, true, up), flat_angles(cam, true, up), flat_angles(cam, pred, up)
    big = a > 45
    turn = np.array(axes)[big].mean(0) if big.any() else np.full(3, np.nan)
    median = lambda x: f"{np.median(x):.0f}" if len(x) else "–"  # noqa: E731
    return [f"rotation error of the box nearest each of {len(a)} parts: median {np.median(a):.0f} deg; under 15 / 30 / 45 "
            f"deg: {(a < 15).mean():.0%} / {(a < 30).mean():.0%} / {(a < 45).mean():.0%}",
            f"its up axis: median {np.median(u):.0f} deg off; the errors over 45 deg turn about the part's x / y / z "
            f"by {turn[0]:.2f} / {turn[1]:.2f} / {turn[2]:.2f} (mean |axis|)",
            f"parts whose front faces the camera: {front.mean():.0%}, median error {median(a[front])} deg; "
            f"the others {median(a[~front])} deg",
            f"fronts about the part's up axis: the predicted one a median {np.median(pred_cam):.0f} deg from the "
            f"direction to the camera, the true one {np.median(true_cam):.0f}; the yaw error (median "
            f"{np.median(yaw):.0f}) correlates {np.corrcoef(yaw, true_cam)[0, 1]:+.2f} with the true front's angle "
            f"to the camera (a model that turns every front to the camera: near +1)"]


def flat_angles(a: np.ndarray, b: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Degrees between the rows of ``a`` and ``b`` once both are flattened about ``up`` (its rows
    unit vectors): with fronts, the yaw between them."""
    def flat(v):
        v = v - (v * up).sum(1, keepdims=True) * up
        return v / np.linalg.norm(v, axis=1, keepdims=True).clip(1e-9)

    return np.degrees(np.arccos(np.clip((flat(a) * flat(b)).sum(1), -1, 1)))


def query_lines(raws: dict, gts: dict) -> list[str]:
    """How far the raw queries of a frame differ: the standard deviation across them of the box sizes,
    rotation matrix entries and category probabilities (against the sizes' and rotations' across the
    frame's parts), and the objectness's spread and correlation with the box's quality (minus its
    corner distance to the nearest part)."""
    from refmodel.metrics import mean_corner_distance

    spread = {"size": [], "rotation": [], "category": [], "part size": [], "part rotation": []}
    scores, quality = [], []
    for frame, props in raws.items():
        kept = [g for g in gts.get(frame, []) if not g["ignore"]]
        if not props or not kept:
            continue
        spread["size"].append(np.std([p["size"] for p in props], 0).mean())
        spread["rotation"].append(np.std([np.ravel(p["rotation"]) for p in props], 0).mean())
        spread["category"].append(np.std([p["category_prob"] for p in props], 0).mean())
        if len(kept) > 1:
            spread["part size"].append(np.std([g["size"] for g in kept], 0).mean())
            spread["part rotation"].append(np.std([np.ravel(g["rotation"]) for g in kept], 0).mean())
        scores += [p["score"] for p in props]
        quality += [-min(mean_corner_distance(p, g) for g in kept) for p in props]
    if not scores:
        return ["queries: no frame has raw queries and parts"]
    m = {k: np.mean(v) if v else float("nan") for k, v in spread.items()}
    lo, hi = np.quantile(scores, [0.1, 0.9])
    r = np.corrcoef(scores, quality)[0, 1] if np.std(scores) > 0 else float("nan")
    return [f"raw queries across a frame (std): size {m['size']:.3f}, rotation entries {m['rotation']:.3f}, category "
            f"probabilities {m['category']:.4f}; the frame's parts: size {m['part size']:.3f}, rotation entries "
            f"{m['part rotation']:.3f}",
            f"objectness of the raw queries: 10th to 90th percentile {lo:.3f} to {hi:.3f}, correlation with the "
            f"box's quality {r:+.2f}"]


def naming_lines(preds: list[dict], raws: dict, gts: dict) -> list[str]:
    """Naming apart from finding: for each non-ignored part, the category of the raw query nearest its
    centre (the query's own head) and of the fused part nearest it (its instance's vote), against
    always naming the split's commonest category."""
    from refmodel.config import CATEGORIES

    own, voted, truth = [], [], []
    for frame, parts in gts.items():
        mine, props = [p for p in preds if p["frame"] == frame], raws.get(frame, [])
        for g in (g for g in parts if not g["ignore"] and props):
            near = lambda ps: min(ps, key=lambda p: np.linalg.norm(p["center"] - g["center"]))  # noqa: E731
            own.append(CATEGORIES[int(np.argmax(near(props)["category_prob"]))] == g["category"])
            voted.append(near(mine)["category"] == g["category"] if mine else False)
            truth.append(g["category"])
    if not truth:
        return ["naming: no part has a query in its frame"]
    _, counts = np.unique(truth, return_counts=True)
    return [f"category of the raw query nearest each part: {np.mean(own):.0%} right; of the fused part nearest it "
            f"(its instance's): {np.mean(voted):.0%}; the commonest category alone: {counts.max() / len(truth):.0%}"]


def grouping_lines(preds: list[dict], gts: dict) -> list[str]:
    """Grouping apart from finding: over the class-agnostic matches at @50, the adjusted Rand index of
    the model's instances against the true ones, and the distance between the instance embeddings of
    two matched parts of one frame, of one true instance and of two. Grouping joins parts closer
    than tau_z (the paper's 1.0): embeddings that have not spread put every part in one instance."""
    from itertools import combinations

    from refmodel.metrics import agnostic_ap, grouping, mean_corner_distance

    _, pairs = agnostic_ap(preds, gts, mean_corner_distance, 0.5, False)
    frames: dict = {}
    for p, g in pairs:
        frames.setdefault(p["frame"], []).append((p, g))
    same, apart = [], []
    for matched in frames.values():
        for (p, g), (q, h) in combinations(matched, 2):
            d = float(np.linalg.norm(np.asarray(p["embed"]) - np.asarray(q["embed"])))
            (same if g["instance"] == h["instance"] else apart).append(d)
    gr = grouping(pairs)
    if not gr["frames"]:
        return ["grouping: no frame has two parts matched at @50"]
    median = lambda x: f"{np.median(x):.3f} ({len(x)} pairs)" if x else "– (no pair)"  # noqa: E731
    return [f"grouping of the parts matched at @50: adjusted Rand index {gr['ari']:.2f} over {gr['frames']} frames, "
            f"{gr['pred_instances_per_frame']:.2f} instances a frame for {gr['gt_instances_per_frame']:.2f}; "
            f"instance embeddings of two matched parts a median {median(same)} apart in one true instance, "
            f"{median(apart)} in two"]


def scene_bootstrap(preds: list[dict], gts: dict, draws: int = 100, seed: int = 0) -> np.ndarray:
    """Class-agnostic AP@50 (corners in order) of the frames' scenes drawn with replacement, ``draws``
    times: the figure's sampling error. A scene's frames share its models, so a split of few
    scenes measures few models however many frames it has."""
    from collections import defaultdict

    from refmodel.metrics import agnostic_ap, mean_corner_distance

    scenes = defaultdict(list)  # split/scene -> its frames
    for key in gts:
        scenes[key.rsplit("/", 1)[0]].append(key)
    groups = list(scenes.values())
    mine = defaultdict(list)
    for p in preds:
        mine[p["frame"]].append(p)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(draws):
        g, ps = {}, []
        for n, s in enumerate(rng.choice(len(groups), len(groups))):
            for key in groups[s]:
                copy = f"{key}#{n}"  # a scene drawn twice counts twice
                g[copy] = [dict(x, frame=copy) for x in gts[key]]
                ps += [dict(x, frame=copy) for x in mine[key]]
        out.append(agnostic_ap(ps, g, mean_corner_distance, 0.5, False)[0])
    return np.array(out)


def bootstrap_lines(preds: list[dict], gts: dict, draws: int = 100) -> list[str]:
    if draws == 0:
        return []
    boot = 100 * scene_bootstrap(preds, gts, draws)
    scenes = len({k.rsplit("/", 1)[0] for k in gts})
    lo, hi = np.percentile(boot, [5, 95])
    return [f"AP@50 (corners in order) over the {scenes} scenes drawn with replacement {len(boot)} times: standard "
            f"error {boot.std():.1f} points, 5th to 95th percentile {lo:.1f} to {hi:.1f}"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks boxes", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a refmodel train run's checkpoint.pt")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--frames", type=int, default=30, help="the first N frames of the split")
    p.add_argument("--mask", choices=("gt", "none"), default="gt",
                   help="the cloud's foreground: the ground truth's (the detector alone) or none")
    p.add_argument("--no-fusion", action="store_true", help="one run of the training queries and box NMS")
    p.add_argument("--draws", type=int, default=100, help="scene resamples for AP@50's sampling error (0: none)")
    p.add_argument("overrides", nargs="*", metavar="key=value",
                   help="the checkpoint's config changed at test, e.g. infer.queries=64 infer.iou_threshold=0.1")
    a = p.parse_args(argv)
    if a.draws < 0:
        print(f"benchmarks boxes: --draws {a.draws}: a count of resamples, 0 or more")
        return 2
    from refmodel.config import ConfigError
    from refmodel.data import DataError
    from refmodel.train import CheckpointError

    t = time.perf_counter()
    try:
        preds, gts, raws = detections(a.checkpoint, a.data, a.split, a.frames, a.mask, not a.no_fusion, a.overrides)
    except (CheckpointError, DataError, ConfigError) as e:
        print(f"benchmarks boxes: {e}")
        return 2
    from refmodel.metrics import box_recall

    fused = {f: [p["corners"] for p in preds if p["frame"] == f] for f in gts}
    raw_corners = {f: [p["corners"] for p in ps] for f, ps in raws.items()}
    read = ", ".join([f"{a.mask} mask", *a.overrides])
    print(f"{len(gts)} frames of {a.split} ({read}) in {time.perf_counter() - t:.0f} s; "
          f"{len(preds) / max(len(gts), 1):.1f} parts a frame; recall @50 of the raw proposals "
          f"{100 * box_recall(raw_corners, gts, 0.5):.1f}%, of the fused parts {100 * box_recall(fused, gts, 0.5):.1f}%")
    print("\n".join(ap_table(preds, gts) + bootstrap_lines(preds, gts, a.draws) + rotation_lines(preds, gts)
                    + query_lines(raws, gts) + naming_lines(preds, raws, gts) + grouping_lines(preds, gts)))
    return 0
