"""The paper's training losses (its Eq. 2 and 3, "Full loss formulation" appendix).

For every decoder layer k the queries are matched to the ground truth (matcher.py) and

    L_k = L_part(refined_k) + L'_part(unrefined_k) + L_instance(k)

with, over the N matched, non-ignored parts (1/N each):
- disentangled corner L1: the 8 corners from (R, c_gt, s_gt), (R_gt, c, s_gt), (R_gt, c_gt, s);
- rotation ||I - R^T R_gt||_F^2;
- joint states: |d - d_gt| for current and max, of the head of the part's own type;
- axis: 1 - a^T a_gt (revolute and prismatic);
- revolute origin: distance from the predicted origin to the ground-truth axis line;
- joint type cross-entropy over all queries (unmatched: "not a part", weighted
  ``background_weight`` as DETR's eos_coef; queries matched to ignored parts: no loss);
- category cross-entropy; occupancy BCE on the part's samples (L_part only);
- instance loss on the embeddings z: intra [eta_ij - tau']_+ (weight lambda_intra) and inter
  [LSE(eta intra) + LSE(-eta inter) + 3 tau']_+, LogSumExp as soft max and min.
L'_part leaves out occupancy, joint type and category. The refiner runs on every layer's
features in training (the paper's "for each layer independently"). All weights are 1 (the
paper's); ``loss.weights`` sets a term's otherwise, the logged terms staying unweighted.
The shape decoder sees each part in its ground-truth box, as in the paper.

Every term is a sum divided by a count that follows from the targets alone (``counts``:
non-ignored parts, the type loss's weight, frames with two parts or more, occupancy samples),
so the counts of a whole optimizer step (all micro-batches of all processes) can divide each
micro-batch's sums, and accumulated or data-parallel gradients equal one large batch's.
"""
from __future__ import annotations

import torch
from torch.nn import functional as F
from torch.profiler import record_function

from .boxes import corners
from .config import RefConfig
from .matcher import hungarian_match

BACKGROUND = 3


def point_line_distance(p, origin, axis):
    v = p - origin
    return (v - (v * axis).sum(-1, keepdim=True) * axis).norm(dim=-1)


def corner_l1(a, b):
    return (a - b).abs().sum(-1).mean(-1)


def part_terms(pred: dict, qb, qi, t: dict, full: bool) -> dict[str, torch.Tensor]:
    """Per matched part (batch index qb, query index qi) loss terms against targets t (flat)."""
    c, R, s = pred["center"][qb, qi], pred["rotation"][qb, qi], pred["size"][qb, qi]
    cg, Rg, sg = t["center"], t["rotation"], t["size"]
    out = {"corners_rot": corner_l1(corners(cg, R, sg), t["corners"]),
           "corners_center": corner_l1(corners(c, Rg, sg), t["corners"]),
           "corners_size": corner_l1(corners(cg, Rg, s), t["corners"]),
           "rotation": ((torch.eye(3, device=R.device) - R.transpose(-1, -2) @ Rg) ** 2).sum((-1, -2))}
    rev, pri = t["type"] == 1, t["type"] == 2
    moving = rev | pri
    zero = torch.zeros_like(out["rotation"])
    state = torch.where(rev, pred["rev_state"][qb, qi], pred["pris_state"][qb, qi])
    smax = torch.where(rev, pred["rev_max"][qb, qi], pred["pris_max"][qb, qi])
    out["state"] = torch.where(moving, (state - t["state"]).abs(), zero)
    out["state_max"] = torch.where(moving, (smax - t["state_max"]).abs(), zero)
    a = pred["axis"][qb, qi]
    out["axis"] = torch.where(moving, 1 - (a * t["axis"]).sum(-1), zero)
    out["origin"] = torch.where(rev, point_line_distance(pred["origin"][qb, qi], t["origin"], t["axis"]), zero)
    if full:
        out["category"] = F.cross_entropy(pred["category_logits"][qb, qi], t["category"], reduction="none")
    return out


def instance_loss(z: torch.Tensor, instance: torch.Tensor, frame: torch.Tensor, margin: float, intra_weight: float):
    """The embedding loss over the matched parts of each frame, summed over frames (those with
    two parts or more: ``counts``' ``frames`` divides it)."""
    losses = []
    for b in frame.unique():
        m = frame == b
        zb, ib = z[m], instance[m]
        if len(zb) < 2:
            continue
        # explicit distances: cdist's fast path clamps tiny distances and zeroes their gradient,
        # which keeps embeddings that start together from ever parting
        eta = ((zb[:, None] - zb[None]) ** 2).sum(-1).add(1e-9).sqrt()
        same = ib[:, None] == ib[None]
        eye = torch.eye(len(zb), dtype=torch.bool, device=z.device)
        intra = same & ~eye
        inter = ~same
        n_same = intra.sum(1).clamp_min(1)
        loss = intra_weight * (F.relu(eta - margin) * intra).sum(1).div(n_same).sum()
        both = intra.any(1) & inter.any(1)
        if both.any():
            big = torch.finfo(eta.dtype).max / 4
            upper = torch.logsumexp(eta.masked_fill(~intra, -big), 1)
            lower = -torch.logsumexp((-eta).masked_fill(~inter, -big), 1)
            loss = loss + F.relu(upper - lower + 3 * margin)[both].sum() / len(zb)
        losses.append(loss)
    return torch.stack(losses).sum() if losses else z.sum() * 0


COUNTS = ("parts", "type_weight", "frames", "occupancy")


class Criterion:
    def __init__(self, cfg: RefConfig):
        self.cfg = cfg

    def counts(self, targets: list[dict], queries: int) -> torch.Tensor:
        """What each term's sum is divided by (``COUNTS``), from a batch's targets: non-ignored
        parts; the type loss's weight (each non-ignored part 1, each query left to "not a part"
        ``background_weight``); frames with two non-ignored parts or more; occupancy samples."""
        bg = self.cfg.loss.background_weight
        parts = type_weight = frames = occupancy = 0.0
        for t in targets:
            ok = ~t["ignore"]
            n = float(ok.sum())
            parts += n
            type_weight += n + bg * max(queries - len(t["type"]), 0)
            frames += n >= 2
            if "occ" in t:
                occupancy += float((ok & t["has_occ"]).sum()) * t["occ"].shape[-1]
        return torch.tensor([parts, type_weight, frames, occupancy])

    def __call__(self, model, out: dict, batch: dict, norm: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
        """Total loss and every term (summed over layers; ``layer{k}/...`` per layer too); each
        term's sum over this batch divided by ``norm`` (``counts`` of the whole step; default:
        this batch's own)."""
        lc, targets = self.cfg.loss, batch["targets"]
        queries = out["layers"][0]["parts"]["center"].shape[1]
        norm = (self.counts(targets, queries) if norm is None else norm).clamp_min(1e-6)
        n_parts, n_type, n_frames, n_occ = (norm[i] for i in range(len(COUNTS)))
        flat = {k: torch.cat([t[k] for t in targets]) for k in targets[0]}
        offsets = torch.tensor([0] + [len(t["type"]) for t in targets]).cumsum(0)
        keep = ~flat["ignore"]
        planes = None
        if keep.any() and "occ" in flat:  # the shape encoder sees each part in its ground-truth box
            frames = torch.cat([torch.full((len(t["type"]),), b) for b, t in enumerate(targets)]).to(flat["center"].device)
            pts, valid = model.part_points(batch["xyz"], frames[keep], flat["center"][keep], flat["rotation"][keep],
                                           flat["size"][keep], self.cfg.data.shape_points, batch.get("generator"))
            with record_function("shape decoder"):
                planes = model.shape.encode(pts, valid)
        total, terms = 0.0, {}
        for k, layer in enumerate(out["layers"]):
            parts, refined = layer["parts"], layer.get("refined")
            judge = refined if refined is not None else parts
            with record_function("matcher"):
                matches = hungarian_match(judge, targets, lc.match_weights)
            qb = torch.cat([torch.full((len(q),), b, dtype=torch.long) for b, (q, _) in enumerate(matches)])
            qi = torch.cat([torch.as_tensor(q, dtype=torch.long) for q, _ in matches])
            gi = torch.cat([torch.as_tensor(g, dtype=torch.long) + offsets[b] for b, (_, g) in enumerate(matches)])
            t = {key: v[gi] for key, v in flat.items()}
            ok = ~t["ignore"]
            layer_terms = {}
            for tag, p, full in (("", judge, True), ("unrefined_", parts, False)):
                if tag and refined is None:
                    continue
                for name, v in part_terms(p, qb[ok], qi[ok], {key: val[ok] for key, val in t.items()}, full).items():
                    layer_terms[tag + name] = v.sum() / n_parts
            layer_terms["type"] = self._type_loss(judge, qb, qi, t["type"], t["ignore"]) / n_type
            layer_terms["instance"] = instance_loss(judge["embed"][qb[ok], qi[ok]], t["instance"][ok], qb[ok],
                                                    lc.embed_margin, lc.intra_weight) / n_frames
            shaped = ok & t["has_occ"] if "has_occ" in t else ok
            if planes is not None and shaped.any():
                # each kept target's position among the kept ones, to pick its planes
                pos = torch.cumsum(keep.long(), 0) - 1
                sel = pos[gi[shaped]]
                with record_function("shape decoder"):
                    logits = model.shape.decode({kk: v[sel] for kk, v in planes.items()}, t["occ_points"][shaped],
                                                judge["shape"][qb[shaped], qi[shaped]])
                layer_terms["occupancy"] = F.binary_cross_entropy_with_logits(
                    logits, t["occ"][shaped], reduction="sum") / n_occ
            else:  # every step logs the same terms (processes add them up key by key)
                layer_terms["occupancy"] = judge["shape"].sum() * 0
            layer_sum = sum(lc.weights.get(name, 1.0) * v for name, v in layer_terms.items())
            total = total + layer_sum
            for name, v in layer_terms.items():
                terms[name] = terms.get(name, 0.0) + float(v.detach())
                terms[f"layer{k}/{name}"] = float(v.detach())
        terms["total"] = float(total.detach())
        return total, terms

    def _type_loss(self, pred, qb, qi, types, ignore):
        """Joint type incl. "not a part" over all queries, summed (``counts``' type weight divides
        it); queries on ignored parts count not."""
        logits = pred["type_logits"]  # (B, Q, 4)
        B, Q, C = logits.shape
        target = torch.full((B, Q), BACKGROUND, dtype=torch.long, device=logits.device)
        target[qb, qi] = types
        weight = torch.ones(B, Q, device=logits.device, dtype=logits.dtype)
        weight[qb[ignore], qi[ignore]] = 0.0
        class_weight = torch.ones(C, device=logits.device, dtype=logits.dtype)
        class_weight[BACKGROUND] = self.cfg.loss.background_weight
        ce = F.cross_entropy(logits.reshape(-1, C), target.reshape(-1), weight=class_weight, reduction="none")
        return (ce * weight.reshape(-1)).sum()
