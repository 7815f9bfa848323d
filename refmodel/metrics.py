"""The paper's metrics ("Metrics" in Experiments; docs/REFMODEL.md says where it is silent).

- Shape mAP per category and mean: predicted instances ranked by score, matched to the
  frame's ground-truth instances of the same category by F-Score >= 80 / 90 %, Chamfer
  distance <= 5 / 1 % and volumetric IoU >= 25 / 50 %.
  * Instance meshes: the union of the part meshes placed by their boxes (ground truth: the
    dataset's watertight.ply), decimated to 10,000 faces; IoU on the union of part volumes.
  * Chamfer distance: Occupancy Networks' Chamfer-L1 -- the mean of accuracy and completeness
    (mean distance of 10,000 surface samples of each to the other), over the ground-truth
    instance's bounding-box diagonal.
  * F-Score (Tatarchenko et al. 2019): harmonic mean of precision and recall of the surface
    samples at a distance of 2% of the ground-truth diagonal (Tatarchenko's 1% of the side of
    a unit volume, for the diagonal of our rooms' objects).
  * IoU: 100,000 points uniform in the union of both instances' boxes, inside = in any part.
  * AP: all-point interpolated (PASCAL VOC 2010+, as 3DETR's ``voc_ap``).
- Part mAP per category and mean: predicted parts (the category of their instance) matched to
  ground-truth parts by the mean L2 distance of the 8 corresponding corners over the ground
  truth part's diameter (box diagonal) <= 10 / 25 / 50 / 70 / 90 % (as ADD).
- Kinematics of parts matched at 70%, as OPD: joint state error (degrees revolute,
  centimetres prismatic), axis orientation error OE (degrees between the axis lines, 0-90),
  minimum distance MD between the revolute axis lines (cm), each only over matched parts
  whose predicted joint type is the ground truth's; the type accuracy of the matched parts
  beside them.
- Precision (the paper's Table 3): true positives over all predictions, per threshold.
- Ignored ground truth (parts of occluded or truncated instances): a prediction whose best
  match is ignored is neither a true nor a false positive; ignored ground truth is no miss.
"""
from __future__ import annotations

from itertools import permutations, product

import numpy as np
from scipy.spatial import cKDTree

from datagen.io import box_corners

SHAPE_THRESHOLDS = {"fscore@80": ("fscore", 0.8), "fscore@90": ("fscore", 0.9), "cd@5": ("cd", 0.05),
                    "cd@1": ("cd", 0.01), "iou@25": ("iou", 0.25), "iou@50": ("iou", 0.5)}
PART_THRESHOLDS = {"@10": 0.1, "@25": 0.25, "@50": 0.5, "@70": 0.7, "@90": 0.9}
HIGHER_IS_BETTER = {"fscore": True, "iou": True, "cd": False, "corner": False}
FSCORE_DISTANCE = 0.02  # of the ground-truth instance diagonal


def chamfer_fscore(pred: np.ndarray, gt: np.ndarray, tau: float) -> tuple[float, float]:
    """Chamfer-L1 (mean of both directions' mean nearest distance) and F-Score at ``tau``."""
    d_pg = cKDTree(gt).query(pred)[0]
    d_gp = cKDTree(pred).query(gt)[0]
    precision, recall = (d_pg < tau).mean(), (d_gp < tau).mean()
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return float((d_pg.mean() + d_gp.mean()) / 2), float(f)


def voc_ap(tp: np.ndarray, fp: np.ndarray, n_gt: int) -> float:
    """All-point interpolated AP of detections already sorted by score."""
    if n_gt == 0:
        return float("nan")
    tp, fp = np.cumsum(tp), np.cumsum(fp)
    rec = tp / n_gt
    prec = tp / np.maximum(tp + fp, 1e-12)
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[0.0], prec, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    i = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def greedy_match(preds: list[dict], gts: dict, value, threshold: float, higher: bool):
    """VOC matching. ``preds``: dicts with ``score``, ``frame``, ``index``; ``gts``: frame ->
    list of dicts with ``ignore``; ``value(pred, gt)`` the metric. Returns tp, fp (in score
    order, ignored matches dropped), the number of non-ignored ground truths and the
    (pred, gt) pairs of the true positives."""
    order = sorted(range(len(preds)), key=lambda i: -preds[i]["score"])
    used = {f: np.zeros(len(g), bool) for f, g in gts.items()}
    tp, fp, pairs = [], [], []
    for i in order:
        p = preds[i]
        cands = gts.get(p["frame"], [])
        if not cands:
            tp.append(0)
            fp.append(1)
            continue
        vals = np.array([value(p, g) for g in cands])
        best = int(np.argmax(vals) if higher else np.argmin(vals))
        good = vals[best] >= threshold if higher else vals[best] <= threshold
        if good and cands[best]["ignore"]:
            continue
        if good and not used[p["frame"]][best]:
            used[p["frame"]][best] = True
            tp.append(1)
            fp.append(0)
            pairs.append((p, cands[best]))
        else:
            tp.append(0)
            fp.append(1)
    n_gt = sum(sum(not g["ignore"] for g in v) for v in gts.values())
    return np.array(tp, float), np.array(fp, float), n_gt, pairs


def mean_corner_distance(p: dict, g: dict) -> float:
    """Mean L2 distance of the 8 corresponding corners over the ground truth diameter."""
    return float(np.linalg.norm(p["corners"] - g["corners"], axis=1).mean() / np.linalg.norm(g["size"]))


def line_distance(o1, a1, o2, a2) -> float:
    n = np.cross(a1, a2)
    if np.linalg.norm(n) < 1e-8:  # parallel
        return float(np.linalg.norm(np.cross(o2 - o1, a1)) / np.linalg.norm(a1))
    return float(abs(np.dot(o2 - o1, n)) / np.linalg.norm(n))


def axis_angle_deg(a, b) -> float:
    """Angle between two axis lines (0-90 degrees)."""
    cos = abs(float(np.dot(a, b))) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-12)
    return float(np.degrees(np.arccos(np.clip(cos, 0, 1))))


def kinematic_errors(pairs) -> dict[str, float]:
    """OPD's rule over matched (prediction, ground truth) pairs: the joint type accuracy over
    every matched part; state, OE and MD only where the ground truth is articulated and the
    predicted type equals its type (MD for revolute parts), so a revolute state is never
    compared with a prismatic one."""
    articulated = [(p, g) for p, g in pairs if g["type"] != 0]
    scored = [(p, g) for p, g in articulated if p["type"] == g["type"]]
    rev = [(p, g) for p, g in scored if g["type"] == 1]
    pris = [(p, g) for p, g in scored if g["type"] == 2]

    def mean(v):
        return float(np.mean(v)) if v else float("nan")

    return {"state_revolute_deg": mean([np.degrees(abs(p["state"] - g["state"])) for p, g in rev]),
            "state_prismatic_cm": mean([100 * abs(p["state"] - g["state"]) for p, g in pris]),
            "oe_deg": mean([axis_angle_deg(p["axis"], g["axis"]) for p, g in scored]),
            "md_cm": mean([100 * line_distance(p["origin"], p["axis"], g["origin"], g["axis"]) for p, g in rev]),
            "type_accuracy": mean([float(p["type"] == g["type"]) for p, g in pairs]),
            "matched": len(pairs), "parts": len(articulated), "scored": len(scored)}


def per_category_ap(preds: list[dict], gts: dict, categories, value, threshold: float, higher: bool):
    """AP per category (predictions and ground truth of that category only), their mean, the
    true-positive pairs, and the precision over all predictions (the paper's Table 3: true
    positives over every prediction that is not matched to an ignored ground truth)."""
    aps, pairs, tps, fps = {}, [], 0.0, 0.0
    for c in categories:
        pc = [p for p in preds if p["category"] == c]
        gc = {f: [g for g in v if g["category"] == c] for f, v in gts.items()}
        tp, fp, n_gt, pr = greedy_match(pc, gc, value, threshold, higher)
        if n_gt:
            aps[c] = voc_ap(tp, fp, n_gt)
        pairs += pr
        tps, fps = tps + tp.sum(), fps + fp.sum()
    valid = [v for v in aps.values() if not np.isnan(v)]
    precision = tps / (tps + fps) if tps + fps else float("nan")
    return aps, (float(np.mean(valid)) if valid else float("nan")), pairs, float(precision)


# --- the error taken apart: finding parts, naming them, grouping them (beside the paper's metrics)

def agnostic_ap(preds: list[dict], gts: dict, value, threshold: float, higher: bool):
    """AP of every prediction against every ground truth, categories ignored (finding parts
    alone), and its true-positive pairs."""
    tp, fp, n_gt, pairs = greedy_match(preds, gts, value, threshold, higher)
    return voc_ap(tp, fp, n_gt), pairs


# the 24 rotations that map a box onto itself: the signed permutation matrices of determinant +1
BOX_SYMMETRIES = np.array([M for M in (np.eye(3)[list(p)] * np.array(s)[:, None] for p in permutations(range(3))
                                       for s in product((1.0, -1.0), repeat=3)) if np.linalg.det(M) > 0])


def symmetric_corner_distance(p: dict, g: dict) -> float:
    """``mean_corner_distance`` of the predicted box relabelled at best: the least over the 24
    rotations M that map a box onto itself, (c, R M, |M^T s|) being the same box with other
    faces called front and top. A box off only by such a rotation scores 0 here (part mAP
    counts it as an error: its corners are matched in order)."""
    R = np.asarray(p["rotation"]) @ BOX_SYMMETRIES  # (24, 3, 3)
    sizes = np.abs(np.einsum("kji,j->ki", BOX_SYMMETRIES, np.asarray(p["size"])))  # |M^T s|
    c = box_corners(np.broadcast_to(np.asarray(p["center"]), (24, 3)), R, sizes)  # (24, 8, 3)
    return float(np.linalg.norm(c - g["corners"], axis=-1).mean(-1).min() / np.linalg.norm(g["size"]))


def ranked_by_error(preds: list[dict], gts: dict, value, higher: bool) -> list[dict]:
    """The predictions scored by their own box quality (the best ``value`` against their frame's
    non-ignored ground truth) instead of their objectness: their AP is what a perfect ranking
    of the same boxes would give. The gap to the model's AP is the ranking's, and the luck of
    boxes it could not tell apart: a ranking that knows the error also picks the proposals that
    happened to turn right."""
    out = []
    for p in preds:
        vals = [value(p, g) for g in gts.get(p["frame"], []) if not g["ignore"]]
        best = (max(vals) if higher else -min(vals)) if vals else -np.inf
        out.append(dict(p, score=best))
    return out


def category_accuracy(pairs) -> float:
    """The share of matched (prediction, ground truth) pairs whose category is right (naming)."""
    return float(np.mean([p["category"] == g["category"] for p, g in pairs])) if pairs else float("nan")


def adjusted_rand_index(a, b) -> float:
    """Hubert and Arabie's adjusted Rand index of two labelings of the same items: 1 for the same
    partition, about 0 for a random one; 1 where both put everything in one group or each item alone."""
    _, ia = np.unique(np.asarray(a), return_inverse=True)
    _, ib = np.unique(np.asarray(b), return_inverse=True)
    table = np.zeros((ia.max() + 1, ib.max() + 1))
    np.add.at(table, (ia, ib), 1)
    pairs = lambda x: (x * (x - 1) / 2).sum()  # noqa: E731
    index, rows, cols, total = pairs(table), pairs(table.sum(1)), pairs(table.sum(0)), pairs(np.array([len(ia)]))
    expected = rows * cols / total if total else 0.0
    top = (rows + cols) / 2
    return 1.0 if top == expected else float((index - expected) / (top - expected))


def grouping(pairs) -> dict:
    """How matched parts are grouped into instances: the adjusted Rand index of predicted against
    true instances over each frame's matched parts, averaged over frames with two matched parts or
    more, and the instances those parts make per frame, predicted and true."""
    frames: dict = {}
    for p, g in pairs:
        frames.setdefault(p["frame"], []).append((p["instance"], g["instance"]))
    scored = [v for v in frames.values() if len(v) >= 2]
    mean = lambda xs: float(np.mean(xs)) if xs else float("nan")  # noqa: E731
    return {"ari": mean([adjusted_rand_index([x for x, _ in v], [y for _, y in v]) for v in scored]),
            "frames": len(scored),
            "pred_instances_per_frame": mean([len({x for x, _ in v}) for v in scored]),
            "gt_instances_per_frame": mean([len({y for _, y in v}) for v in scored])}


def box_recall(corners_by_frame: dict, gts: dict, threshold: float) -> float:
    """The share of non-ignored ground-truth parts that some box of their frame (any score)
    matches: mean corner distance at most ``threshold`` x the part's diagonal."""
    found = total = 0
    for frame, gs in gts.items():
        keep = [g for g in gs if not g["ignore"]]
        total += len(keep)
        boxes = corners_by_frame.get(frame)
        if not keep or boxes is None or len(boxes) == 0:
            continue
        gc = np.stack([g["corners"] for g in keep])  # (G, 8, 3)
        diag = np.array([np.linalg.norm(g["size"]) for g in keep])
        d = np.linalg.norm(np.asarray(boxes)[:, None] - gc[None], axis=-1).mean(-1) / diag  # (P, G)
        found += int((d <= threshold).any(0).sum())
    return found / total if total else float("nan")
