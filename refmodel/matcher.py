"""One-to-one matching of part proposals to ground-truth parts (the paper's set matching).

In: per frame, predictions of Q queries -- box corners (Q, 8, 3), centres (Q, 3), joint-type
probabilities (Q, 4; the last column is "not a part") -- and the frame's G target parts:
corners (G, 8, 3), centres (G, 3), joint types (G,) in {0 fixed, 1 revolute, 2 prismatic}.
Out: per frame, (query indices, target indices) of equal length min(Q, G) that minimise

    C = λ1 ||B - B_gt||_1 + λ2 ||c - c_gt||_1 - λ3 p(y_gt) + λ4 p(not a part)

with ||B - B_gt||_1 the mean L1 distance of the 8 corresponding corners and ||c - c_gt||_1
of the centres (λ = 8, 10, 1, 5 in the paper). The paper prints the last term as
+λ4 (1 - y_bg), which would reward a query for looking like background; 3DETR's matcher,
which the paper follows, adds -λ4·objectness, i.e. λ4·p(not a part) up to a constant: that
is the term here. Ignored ground truth (parts of occluded or truncated instances) is matched
like the rest, so a query on it is neither a positive nor pushed to background; the
criterion skips it. The assignment is scipy's ``linear_sum_assignment`` (Hungarian).
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment


def match_cost(pred_corners, pred_center, pred_type_prob, tgt_corners, tgt_center, tgt_type,
               weights=(8.0, 10.0, 1.0, 5.0)) -> torch.Tensor:
    """The (Q, G) cost matrix of one frame."""
    l1, l2, l3, l4 = weights
    corner = (pred_corners[:, None] - tgt_corners[None]).abs().sum(-1).mean(-1)  # (Q, G)
    center = (pred_center[:, None] - tgt_center[None]).abs().sum(-1)
    p_type = pred_type_prob[:, tgt_type]  # (Q, G)
    p_bg = pred_type_prob[:, -1:]
    return l1 * corner + l2 * center - l3 * p_type + l4 * p_bg


@torch.no_grad()
def hungarian_match(pred: dict, targets: list[dict], weights=(8.0, 10.0, 1.0, 5.0)) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame b: ``pred`` holds batched (B, Q, ...) ``corners``, ``center``, ``type_prob``;
    ``targets[b]`` holds ``corners``, ``center``, ``type`` of its G_b parts."""
    out = []
    for b, t in enumerate(targets):
        if len(t["type"]) == 0:
            out.append((np.zeros(0, np.int64), np.zeros(0, np.int64)))
            continue
        C = match_cost(pred["corners"][b], pred["center"][b], pred["type_prob"][b], t["corners"], t["center"], t["type"],
                       weights)
        q, g = linear_sum_assignment(C.detach().float().cpu().numpy())
        out.append((q.astype(np.int64), g.astype(np.int64)))
    return out
