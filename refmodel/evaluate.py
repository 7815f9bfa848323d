"""``refmodel eval``: prediction files (predictions.py) scored as the paper's Tables 1-3.

In: a dataset, a prediction folder of one of its splits. Out: ``metrics.json`` and
``metrics.md``: shape mAP (Table 1), part mAP with the precision of Table 3, the kinematic
errors of parts matched at 70% (Table 2, OPD's rule), the part error taken apart (finding:
class-agnostic part mAP and the recall of the proposals before and after fusion; naming: the
category accuracy of those matches; grouping: the adjusted Rand index of their instances), and
the foreground mask the clouds were lifted from (its source, and its IoU, precision and recall against the ground-truth
foreground, every object pixel). Every prediction file is read and checked before anything
is written (predictions.py): a bad one stops the run with one line.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.io import box_corners

from .config import CATEGORIES, JOINT_TYPES, MASK_SOURCES
from .metrics import (FSCORE_DISTANCE, PART_THRESHOLDS, SHAPE_THRESHOLDS, agnostic_ap, box_recall, category_accuracy,
                      chamfer_fscore, grouping, kinematic_errors, mean_corner_distance, per_category_ap,
                      ranked_by_error, symmetric_corner_distance)
from .predictions import (MASK_FILE, PREDICTION_FILE, PROPOSALS_FILE, PredictionError, frame_key, read_depths,
                          read_prediction, read_proposals)

PART_RULE = ("mAP@t: a predicted part matches a ground-truth part when the mean distance of their 8 corresponding "
             "corners is at most t x the ground-truth part's diameter (its box diagonal); docs/REFMODEL.md")


def _placed(mesh_path: Path, c, R, s):
    import trimesh

    try:
        m = trimesh.load(mesh_path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many kinds on a damaged file
        raise PredictionError(f"{mesh_path}: not a readable mesh ({e.__class__.__name__})") from None
    if len(m.faces) == 0:
        raise PredictionError(f"{mesh_path}: a mesh without faces")
    T = np.eye(4)
    T[:3, :3] = np.asarray(R) @ np.diag(s)
    T[:3, 3] = c
    return m.apply_transform(T)


def _instance_geometry(meshes: list, n_surface: int, faces: int, rng) -> dict:
    """Surface samples of the union of the instance's placed part meshes, and the part meshes."""
    import trimesh

    out = {"meshes": meshes, "points": None, "lo": None, "hi": None}
    if not meshes:
        return out
    try:
        union = trimesh.boolean.union(meshes, engine="manifold") if len(meshes) > 1 else meshes[0]
    except Exception:  # not every predicted mesh is a clean volume
        union = trimesh.util.concatenate(meshes)
    if len(union.faces) > faces:  # its surface is sampled, its inside never tested: seams may open
        union = union.simplify_quadric_decimation(face_count=int(faces))
    pts, _ = trimesh.sample.sample_surface(union, n_surface, seed=int(rng.integers(2**31)))
    allv = np.concatenate([m.vertices for m in meshes])
    out.update(points=pts, lo=allv.min(0), hi=allv.max(0))
    return out


def inside_any(meshes: list, pts: np.ndarray) -> np.ndarray:
    """Points inside any of the meshes, each tested by an intersector freed after it: trimesh
    keeps one per mesh (``mesh.contains``), each an Embree scene with a device of its own, and
    about a thousand of them alive crash the process (a frame predicted with no mask has that many).
    Only the points in a mesh's bounds are cast (the others cannot be inside a closed mesh): a part
    holds a small share of its pair's sampling box, so this casts a few times fewer rays."""
    from trimesh.ray import has_embree

    if has_embree:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    else:
        from trimesh.ray.ray_triangle import RayMeshIntersector
    inside = np.zeros(len(pts), bool)
    for m in meshes:
        lo, hi = m.bounds
        near = np.flatnonzero(np.all((pts >= lo) & (pts <= hi), axis=1))
        if len(near):
            inside[near] |= RayMeshIntersector(m).contains_points(pts[near])
    return inside


def _volume_iou(a: dict, b: dict, n: int, rng) -> float:
    if not a["meshes"] or not b["meshes"]:
        return 0.0
    lo, hi = np.minimum(a["lo"], b["lo"]), np.maximum(a["hi"], b["hi"])
    pts = rng.uniform(lo, hi, (n, 3))
    ia, ib = inside_any(a["meshes"], pts), inside_any(b["meshes"], pts)
    union = (ia | ib).sum()
    return float((ia & ib).sum() / union) if union else 0.0


@dataclass(frozen=True)
class ShapeSampling:
    """Surface samples an instance, volume samples a pair, and the faces an instance's union keeps."""

    surface: int = 10000
    volume: int = 100000
    faces: int = 10000


FRAMES_PER_WORKER = 2  # frames a shape worker scores before a fresh one takes over (one frame may take 2.7 GB)


def shape_values(gt_inst: dict, pr_inst: dict, sampling: ShapeSampling) -> dict:
    """(id(pred instance), id(true instance)) -> {cd, fscore, iou} for every pair of one frame and
    one category (the pairs per-category AP compares), a frame at a time in a worker process that
    a fresh one replaces every ``FRAMES_PER_WORKER`` frames: manifold3d 4.0 keeps about 36 MB of
    every union it makes (a 60-frame eval grew to 11 GB, two of them beside each other filled the
    machine), and a process that ends gives it all back. The random stream passes from frame to
    frame through the workers, so the values are those of one process scoring every frame."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from contextlib import ExitStack
    from functools import partial

    rng = np.random.default_rng(0)
    out = {}
    with ExitStack() as stack:
        score = frame_shape_values  # what one worker would score whole is scored here, without its start
        if len(gt_inst) > FRAMES_PER_WORKER:  # a worker that dies (killed for memory) fails the eval, never hangs it
            pool = stack.enter_context(ProcessPoolExecutor(1, multiprocessing.get_context("spawn"),
                                                           max_tasks_per_child=FRAMES_PER_WORKER))
            score = partial(_in_worker, pool)
        for key, gts in gt_inst.items():
            preds = pr_inst.get(key, [])
            values, rng = score(gts, preds, sampling, rng)
            out.update({(id(preds[i]), id(gts[j])): v for (i, j), v in values.items()})
    return out


def _in_worker(pool, *args):
    return pool.submit(frame_shape_values, *args).result()


def frame_shape_values(gts: list, preds: list, sampling: ShapeSampling, rng) -> tuple[dict, object]:
    """One frame's (pred index, true index) -> {cd, fscore, iou}, and the random stream after it."""
    placed = [[_placed(p["mesh_path"], p["center"], p["rotation"], p["size"]) for p in ins["parts"] if p["mesh_path"]]
              for ins in gts + preds]
    geo = [_instance_geometry(meshes, sampling.surface, sampling.faces, rng) for meshes in placed]
    out = {}
    for i, p in enumerate(preds):
        for j, g in enumerate(gts):
            if g["category"] != p["category"]:
                continue
            a, b = geo[len(gts) + i], geo[j]
            if a["points"] is None or b["points"] is None:
                out[(i, j)] = {"cd": float("inf"), "fscore": 0.0, "iou": 0.0}
                continue
            diag = float(np.linalg.norm(b["hi"] - b["lo"]))
            cd, f = chamfer_fscore(a["points"], b["points"], FSCORE_DISTANCE * diag)
            out[(i, j)] = {"cd": cd / diag, "fscore": f, "iou": _volume_iou(a, b, sampling.volume, rng)}
    return out, rng


def load_ground_truth(ds, refs, on_frame=None) -> tuple[dict, dict]:
    """frame -> parts and frame -> instances (with their parts), camera frame; ``on_frame(ref,
    frame)`` sees each frame as it is read (the mask score), so a frame is read once."""
    parts, instances = {}, {}
    for ref in refs:
        f = ds.load(ref)
        if on_frame is not None:
            on_frame(ref, f)
        key = frame_key(ref)
        inst = {i.id: i for i in f.instances}
        ps = []
        for p in f.parts:
            mesh = ds.part_shape_path(p, "watertight.ply")
            ps.append({"frame": key, "category": inst[p.instance].category, "instance": p.instance,
                       "ignore": inst[p.instance].ignored, "type": JOINT_TYPES.index(p.joint.type),
                       "center": p.box.center, "rotation": p.box.rotation, "size": p.box.size,
                       "corners": box_corners(p.box.center, p.box.rotation, p.box.size), "axis": p.joint.axis,
                       "origin": p.joint.origin, "state": p.joint.state, "state_max": p.joint.state_max,
                       "mesh_path": mesh if mesh.exists() else None})
        parts[key] = ps
        instances[key] = [{"frame": key, "id": i.id, "category": i.category, "ignore": i.ignored,
                           "parts": [p for p in ps if p["instance"] == i.id]} for i in f.instances]
    return parts, instances


def load_predictions(pred_root: Path, refs, dataset: str | None = None) -> tuple[dict, dict, tuple[str, str]]:
    """frame -> predicted parts and frame -> predicted instances (camera frame), and the one mask
    source the frames were predicted with and the one their model was trained on. ``dataset``:
    the scored dataset's config hash, which every file that names one must name."""
    parts, instances, sources, runs = {}, {}, set(), {}
    for ref in refs:
        key = frame_key(ref)
        got = read_prediction(pred_root / key / PREDICTION_FILE, key)
        ps, prov = got.parts, got.prov
        sources.add((prov.mask, prov.trained))
        runs.setdefault(prov.predicted_by, key)
        if dataset and prov.dataset and prov.dataset != dataset:
            raise PredictionError(f"{pred_root / key / PREDICTION_FILE}: predicted from another dataset (config hash "
                                  f"{prov.dataset}, this one's {dataset}); predict this dataset's frames")
        for p in ps:
            p["frame"] = key
        parts[key] = ps
        ids = sorted({p["instance"] for p in ps})
        instances[key] = [{"frame": key, "id": i, "category": next(p["category"] for p in ps if p["instance"] == i),
                           "score": float(np.mean([p["score"] for p in ps if p["instance"] == i])),
                           "parts": [p for p in ps if p["instance"] == i]} for i in ids]
    if len(runs) > 1:  # a folder predicted again with another model or fewer frames
        (a, fa), (b, fb) = list(runs.items())[:2]
        raise PredictionError(f"{pred_root}: frames of two predict runs (predicted_by {a} in {fa}, {b} in {fb}); "
                              "predict the split into a folder of its own")
    if len(sources) > 1:
        raise PredictionError(f"{pred_root}: frames predicted with different masks (test, trained) {sorted(sources)}; "
                              "predict the split with one --mask and one checkpoint")
    return parts, instances, sources.pop()


class MaskScore:
    """IoU, precision and recall of predict's mask.png against the ground-truth foreground (every
    object pixel), pooled over the frames ``add`` is given; ``result`` None where a frame has no
    mask (predict wrote none)."""

    def __init__(self, pred_root: Path):
        self.root, self.tp, self.fp, self.fn, self.missing = pred_root, 0, 0, 0, False

    def add(self, ref, frame) -> None:
        from PIL import Image

        from .frames import object_mask

        f = self.root / frame_key(ref) / MASK_FILE
        if self.missing or not f.is_file():
            self.missing = True
            return
        try:
            with Image.open(f) as im:
                pred = np.asarray(im) > 0
        except (OSError, ValueError) as e:
            raise PredictionError(f"{f}: not a readable PNG ({e.__class__.__name__})") from None
        gt = object_mask(frame)
        if pred.shape != gt.shape:
            raise PredictionError(f"{f}: mask is {pred.shape[1]}x{pred.shape[0]}, the frame {gt.shape[1]}x{gt.shape[0]}")
        self.tp += int((pred & gt).sum())
        self.fp += int((pred & ~gt).sum())
        self.fn += int((~pred & gt).sum())

    def result(self) -> dict | None:
        if self.missing:
            return None
        tp, fp, fn = self.tp, self.fp, self.fn
        return {"iou": tp / max(tp + fp + fn, 1), "precision": tp / max(tp + fp, 1), "recall": tp / max(tp + fn, 1)}


def evaluate(data: str | Path, pred: str | Path, split: str = "test", frames: int | None = None, *,
             n_surface: int = 10000, n_volume: int = 100000, faces: int = 10000, progress: bool = True,
             mask_only: bool = False) -> dict:
    """The scores of ``pred`` (module docstring); ``mask_only``: the foreground mask's alone (a
    segmentation model's, written by ``predict --oracle``), no shape or part scored."""
    from .frames import open_split

    ds, refs = open_split(data, split, frames)
    score = MaskScore(Path(pred))
    if mask_only:  # no part is scored: the frames are read for their masks alone
        for ref in refs:
            score.add(ref, ds.load(ref))
    else:
        gt_parts, gt_inst = load_ground_truth(ds, refs, score.add)
    pr_parts, pr_inst, (source, trained) = load_predictions(Path(pred), refs, ds.info.get("config_hash"))
    masks = score.result()
    if mask_only and masks is None:
        raise PredictionError(f"{pred}: a frame without {MASK_FILE}, --mask-only has no mask to score")
    head = {"frames": len(refs),
            "mask": {"source": source, "trained": trained, "label": mask_label(source, trained), **(masks or {})},
            "depth": read_depths(Path(pred))}
    if mask_only:
        return head
    cache = shape_values(gt_inst, pr_inst, ShapeSampling(n_surface, n_volume, faces))

    def shape_value(kind):
        def value(p, g):
            return cache[(id(p), id(g))][kind]
        return value

    preds_i = [i for v in pr_inst.values() for i in v]
    results = {**head, "shape_map": {}, "shape_ap": {}, "part_map": {}, "part_ap": {}, "part_precision": {}}
    for name, (kind, thr) in SHAPE_THRESHOLDS.items():
        aps, mean, _, _ = per_category_ap(preds_i, gt_inst, CATEGORIES, shape_value(kind), thr, kind != "cd")
        results["shape_map"][name], results["shape_ap"][name] = mean, aps
    preds_p = [p for v in pr_parts.values() for p in v]
    pairs70 = []
    for name, thr in PART_THRESHOLDS.items():
        aps, mean, pairs, precision = per_category_ap(preds_p, gt_parts, CATEGORIES, mean_corner_distance, thr, False)
        results["part_map"][name], results["part_ap"][name], results["part_precision"][name] = mean, aps, precision
        if name == "@70":
            pairs70 = pairs
    results["kinematics"] = kinematic_errors(pairs70)
    results.update(decomposition(pr_parts, gt_parts, Path(pred), refs))
    results["counts"] = {"gt_instances": sum(not i["ignore"] for v in gt_inst.values() for i in v),
                         "gt_parts": sum(not p["ignore"] for v in gt_parts.values() for p in v),
                         "pred_instances": len(preds_i), "pred_parts": len(preds_p)}
    return results


def mask_label(source: str, trained: str) -> str:
    """The row's name in the paper's terms: Ours-BG is a model trained and tested without a mask;
    a masked model tested without one is an extra."""
    if source == "none" and trained not in ("none", "unrecorded"):
        return f"no mask, a model trained on the {trained} mask's clouds (an extra; the paper's Ours-BG trains without one)"
    if source == "none" and trained == "none":
        return "no mask, trained without one (the paper's 'Ours-BG')"
    return MASK_SOURCES.get(source, "not recorded by the prediction files")


def decomposition(pred_parts: dict, gts: dict, pred_root: Path, refs) -> dict:
    """The part error taken apart (``pred_parts``: frame -> predicted parts), at every threshold:
    finding (class-agnostic part mAP; recall of the raw proposals, every query before fusion, and
    of the fused parts), ranking and orienting the boxes found (the class-agnostic mAP with the
    predictions ranked by their true box error, and with the boxes' corners matched up to the
    box's symmetries), naming (the category accuracy of the class-agnostic matches) and grouping
    (instances of the matches at @50)."""
    raw = {frame_key(r): read_proposals(pred_root / frame_key(r) / PROPOSALS_FILE) for r in refs}
    has_raw = all(v is not None for v in raw.values())
    preds = [p for ps in pred_parts.values() for p in ps]
    fused = {f: np.stack([p["corners"] for p in ps]) if ps else np.zeros((0, 8, 3)) for f, ps in pred_parts.items()}
    ranked = ranked_by_error(preds, gts, mean_corner_distance, False)
    out = {"part_map_agnostic": {}, "category_accuracy": {}, "recall_raw": {} if has_raw else None, "recall_fused": {},
           "part_map_agnostic_ranked": {}, "part_map_agnostic_symmetric": {}}
    for name, thr in PART_THRESHOLDS.items():
        ap, pairs = agnostic_ap(preds, gts, mean_corner_distance, thr, False)
        out["part_map_agnostic"][name], out["category_accuracy"][name] = ap, category_accuracy(pairs)
        out["part_map_agnostic_ranked"][name] = agnostic_ap(ranked, gts, mean_corner_distance, thr, False)[0]
        out["part_map_agnostic_symmetric"][name] = agnostic_ap(preds, gts, symmetric_corner_distance, thr, False)[0]
        out["recall_fused"][name] = box_recall(fused, gts, thr)
        if has_raw:
            out["recall_raw"][name] = box_recall(raw, gts, thr)
        if name == "@50":
            out["grouping"] = grouping(pairs)
    return out


def _pct(v) -> str:
    return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{100 * v:.2f}"


def mask_line(r: dict) -> str:
    """The line of the clouds' foreground: its source, and its scores where predict wrote masks."""
    m = r["mask"]
    line = f"Input mask: **{m['source']}**, {m['label']}"
    depth = r.get("depth", {"source": "exact", "trained": "exact"})
    if "sensor" in depth.values():
        line = f"Depth: **{depth['source']}** (trained on {depth['trained']}). " + line
    if "iou" in m:
        line += (f"; against the ground-truth foreground: IoU {_pct(m['iou'])}, precision {_pct(m['precision'])}, "
                 f"recall {_pct(m['recall'])}")
    return line + "."


def markdown(r: dict, name: str = "model") -> str:
    if "shape_map" not in r:  # eval --mask-only
        return f"{mask_line(r)}\n\n{r['frames']} frames of {name}; the mask alone scored (--mask-only).\n"
    s, p, k = r["shape_map"], r["part_map"], r["kinematics"]
    lines = [mask_line(r), "", "## Shape mAP (paper Table 1)", "",
             "| | F-Score@80% | F-Score@90% | CD@5% | CD@1% | IoU@25% | IoU@50% |", "|---|---|---|---|---|---|---|",
             f"| {name} | " + " | ".join(_pct(s[x]) for x in SHAPE_THRESHOLDS) + " |", "",
             "### Per category (F-Score@80% / CD@5% / IoU@25%)", "", "| category | " + " | ".join(SHAPE_THRESHOLDS) + " |",
             "|---|" + "---|" * len(SHAPE_THRESHOLDS)]
    for c in CATEGORIES:
        if any(c in r["shape_ap"][x] for x in SHAPE_THRESHOLDS):
            lines.append(f"| {c} | " + " | ".join(_pct(r["shape_ap"][x].get(c)) for x in SHAPE_THRESHOLDS) + " |")
    lines += ["", "## Part detection mAP and precision", "", PART_RULE + ".", "",
              "| | " + " | ".join(f"mAP{x}" for x in PART_THRESHOLDS) + " |", "|---|" + "---|" * len(PART_THRESHOLDS),
              f"| {name} | " + " | ".join(_pct(p[x]) for x in PART_THRESHOLDS) + " |",
              "| precision | " + " | ".join(_pct(r["part_precision"][x]) for x in PART_THRESHOLDS) + " |", "",
              "Paper Table 3 (its columns): | mAP@90 | Precision | F-Score@90% |", "|---|---|---|---|",
              f"| {name} | {_pct(p['@90'])} | {_pct(r['part_precision']['@90'])} | {_pct(s['fscore@90'])} |"]

    def f(v, unit):
        return "–" if np.isnan(v) else f"{v:.2f}{unit}"

    lines += decomposition_lines(r, name)
    lines += ["", "## Joint parameters of parts matched at 70% (paper Table 2, OPD's rule)", "",
              "State, OE and MD over matched articulated parts whose predicted joint type is the ground truth's "
              "(MD: revolute only); type accuracy over every matched part.", "",
              "| | State ↓ | OE ↓ | MD ↓ | type accuracy | articulated parts (right type) |", "|---|---|---|---|---|---|",
              f"| {name} | {f(k['state_revolute_deg'], '°')}/{f(k['state_prismatic_cm'], ' cm')} | {f(k['oe_deg'], '°')} | "
              f"{f(k['md_cm'], ' cm')} | {_pct(k['type_accuracy'])} | {k['parts']} ({k['scored']}) |", "",
              f"{r['frames']} frames; ground truth {r['counts']['gt_instances']} instances / {r['counts']['gt_parts']} parts "
              f"(not ignored); predicted {r['counts']['pred_instances']} instances / {r['counts']['pred_parts']} parts."]
    return "\n".join(lines) + "\n"


def decomposition_lines(r: dict, name: str) -> list[str]:
    """The table of finding, naming and grouping parts (metrics.json from before it has none)."""
    if "part_map_agnostic" not in r:
        return []
    g, raw = r["grouping"], r["recall_raw"]
    rows = [("class-agnostic mAP (finding parts)", r["part_map_agnostic"]),
            ("category accuracy of those matches (naming)", r["category_accuracy"]),
            ("recall of the raw proposals (every query, before fusion)", raw),
            ("recall of the fused parts (any score)", r["recall_fused"]),
            ("class-agnostic mAP, ranked by true box error (a perfect objectness)", r.get("part_map_agnostic_ranked")),
            ("class-agnostic mAP, corners matched up to the box's 24 symmetries (front and top forgiven)",
             r.get("part_map_agnostic_symmetric"))]
    lines = ["", "## Where the part error is: finding, naming, grouping", "",
             "Beside the per-category mAP above: every prediction matched to every ground-truth part, categories "
             "ignored; the share of those matches with the right category; the recall of the boxes before and "
             "after fusion; the same mAP if the boxes were ranked by their true error instead of their objectness, "
             "and if a box that is the part's but with other faces called front or top counted.", "",
             "| " + name + " | " + " | ".join(PART_THRESHOLDS) + " |", "|---|" + "---|" * len(PART_THRESHOLDS)]
    lines += [f"| {label} | " + " | ".join(_pct(v.get(x)) if v is not None else "–" for x in PART_THRESHOLDS) + " |"
              for label, v in rows]
    ari = "–" if g["ari"] != g["ari"] else f"{g['ari']:.3f}"
    lines += ["", f"Grouping of the parts matched at @50 (class-agnostic): adjusted Rand index {ari} over "
                  f"{g['frames']} frames with two matched parts or more; they make {g['pred_instances_per_frame']:.2f} "
                  f"predicted and {g['gt_instances_per_frame']:.2f} true instances a frame."
              if g["frames"] else "Grouping: no frame has two parts matched at @50."]
    return lines


def write_report(r: dict, out: Path, name: str) -> str:
    """metrics.json and metrics.md in ``out`` (after every prediction file was read)."""
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / ".metrics.json.tmp"
    tmp.write_text(json.dumps(r, indent=1))
    tmp.replace(out / "metrics.json")
    text = markdown(r, name)
    (out / "metrics.md").write_text(text)
    return text
