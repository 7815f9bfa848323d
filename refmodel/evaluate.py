"""``refmodel predict`` and ``refmodel eval``: prediction files any method can write, scored as
the paper's Tables 1 and 2 (docs/PREDICTIONS.md).

predict writes, per frame, ``PRED/<split>/<scene>/<frame>/prediction.json`` and the part
meshes it names (normalized part box space, like the dataset's watertight.ply); ``--oracle``
writes the ground truth itself (score 1, the dataset's own meshes): the self-check of the
whole evaluation path. eval reads a dataset and a prediction folder and writes
``metrics.json`` and ``metrics.md``.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .config import CATEGORIES, JOINT_TYPES
from .metrics import (FSCORE_DISTANCE, PART_THRESHOLDS, SHAPE_THRESHOLDS, chamfer_fscore, kinematic_errors,
                      mean_corner_distance, per_category_ap)

PRED_FORMAT = "refmodel-prediction/1"
SIGNS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=np.float64) - 0.5


class PredictionError(ValueError):
    pass


def _corners(c, R, s):
    return np.asarray(c) + (SIGNS * np.asarray(s)) @ np.asarray(R).T


def _frame_key(ref) -> str:
    return f"{ref.split}/{ref.scene}/{ref.frame}"


def _write(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(path)


def part_record(p: dict, mesh_name: str | None) -> dict:
    return {"score": float(p["score"]), "category": p["category"], "instance": int(p["instance"]),
            "box": {"center": np.asarray(p["center"]).tolist(), "rotation": np.asarray(p["rotation"]).tolist(),
                    "size": np.asarray(p["size"]).tolist()},
            "joint": {"type": JOINT_TYPES[int(p["type"])], "axis": np.asarray(p["axis"]).tolist(),
                      "origin": np.asarray(p["origin"]).tolist(), "state": float(p["state"]),
                      "state_max": float(p["state_max"])},
            "mesh": mesh_name}


def oracle_parts(ds, frame) -> list[tuple[dict, Path | None]]:
    inst = {i.id: i for i in frame.instances}
    out = []
    for p in frame.parts:
        j = p.joint
        d = {"score": 1.0, "category": inst[p.instance].category, "instance": p.instance, "center": p.box.center,
             "rotation": p.box.rotation, "size": p.box.size, "type": JOINT_TYPES.index(j.type), "axis": j.axis,
             "origin": j.origin, "state": j.state, "state_max": j.state_max}
        mesh = ds.part_shape_path(p, "watertight.ply")
        out.append((d, mesh if mesh.exists() else None))
    return out


def predict(data: str | Path, out: str | Path, split: str = "test", checkpoint: str | Path | None = None,
            oracle: bool = False, vis: bool = False, fusion: bool | None = None, frames: int | None = None,
            progress: bool = True, overrides=()) -> dict:
    from .data import FrameDataset, collate

    out = Path(out)
    if oracle:
        from .config import Config

        cfg, model = Config(), None
    else:
        if checkpoint is None or not Path(checkpoint).is_file():
            raise PredictionError(f"checkpoint {checkpoint} does not exist")
        from .train import load_model

        from .config import with_overrides

        model, cfg = load_model(checkpoint)
        cfg = with_overrides(cfg, overrides)
    ds = FrameDataset(data, split, cfg, train=False, frames=frames)
    import torch

    gen = torch.Generator().manual_seed(cfg.seed)
    times = []
    it = range(len(ds))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="predict", unit="frame", file=sys.stderr)
    for i in it:
        ref = ds.refs[i]
        fdir = out / ref.split / ref.scene / ref.frame
        fdir.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        if oracle:
            frame = ds.load(ref)
            records = []
            for k, (p, mesh) in enumerate(oracle_parts(ds.ds, frame)):
                name = None
                if mesh is not None:
                    name = f"part_{k:02d}.ply"
                    shutil.copyfile(mesh, fdir / name)
                records.append(part_record(p, name))
        else:
            from .inference import detect, part_meshes, to_camera

            batch = collate([ds[i]])
            parts = detect(model, batch, cfg, gen, fusion)
            part_meshes(model, batch, parts, cfg, gen)
            parts = to_camera(parts, batch["offset"][0].numpy())
            records = []
            for k, p in enumerate(parts):
                name = None
                if p.get("mesh") is not None:
                    name = f"part_{k:02d}.ply"
                    p["mesh"].export(fdir / name)
                records.append(part_record(p, name))
        times.append(time.perf_counter() - t)
        _write(fdir / "prediction.json", {"format": PRED_FORMAT, "frame": _frame_key(ref), "parts": records})
        if vis:
            from .visualize import draw_prediction

            draw_prediction(ds.load(ref), records, fdir)
    return {"frames": len(ds), "seconds_per_frame": float(np.mean(times)) if times else 0.0}


# --- evaluation ---------------------------------------------------------------------------------

def _placed(mesh_path: Path, c, R, s):
    import trimesh

    m = trimesh.load(mesh_path, process=False, force="mesh")
    T = np.eye(4)
    T[:3, :3] = np.asarray(R) @ np.diag(s)
    T[:3, 3] = c
    return m.apply_transform(T)


def _instance_geometry(parts: list[dict], n_surface: int, faces: int, rng) -> dict:
    """Surface samples of the union of the instance's placed part meshes, and the part meshes."""
    import trimesh

    meshes = [p["mesh_world"] for p in parts if p.get("mesh_world") is not None]
    out = {"meshes": meshes, "points": None, "lo": None, "hi": None}
    if not meshes:
        return out
    try:
        union = trimesh.boolean.union(meshes, engine="manifold") if len(meshes) > 1 else meshes[0]
    except Exception:  # not every predicted mesh is a clean volume
        union = trimesh.util.concatenate(meshes)
    if len(union.faces) > faces:
        from .inference import decimate

        union = decimate(union, faces)
    pts, _ = trimesh.sample.sample_surface(union, n_surface, seed=int(rng.integers(2**31)))
    allv = np.concatenate([m.vertices for m in meshes])
    out.update(points=pts, lo=allv.min(0), hi=allv.max(0))
    return out


def _volume_iou(a: dict, b: dict, n: int, rng) -> float:
    if not a["meshes"] or not b["meshes"]:
        return 0.0
    lo, hi = np.minimum(a["lo"], b["lo"]), np.maximum(a["hi"], b["hi"])
    pts = rng.uniform(lo, hi, (n, 3))
    ia = np.any([m.contains(pts) for m in a["meshes"]], axis=0)
    ib = np.any([m.contains(pts) for m in b["meshes"]], axis=0)
    union = (ia | ib).sum()
    return float((ia & ib).sum() / union) if union else 0.0


def load_ground_truth(ds, refs) -> tuple[dict, dict]:
    """frame -> parts and frame -> instances (with their parts), camera frame."""
    parts, instances = {}, {}
    for ref in refs:
        f = ds.load(ref)
        key = _frame_key(ref)
        inst = {i.id: i for i in f.instances}
        ps = []
        for p in f.parts:
            mesh = ds.part_shape_path(p, "watertight.ply")
            ps.append({"frame": key, "category": inst[p.instance].category, "instance": p.instance,
                       "ignore": inst[p.instance].ignored, "type": JOINT_TYPES.index(p.joint.type),
                       "center": p.box.center, "rotation": p.box.rotation, "size": p.box.size,
                       "corners": _corners(p.box.center, p.box.rotation, p.box.size), "axis": p.joint.axis,
                       "origin": p.joint.origin, "state": p.joint.state, "state_max": p.joint.state_max,
                       "mesh_path": mesh if mesh.exists() else None})
        parts[key] = ps
        instances[key] = [{"frame": key, "id": i.id, "category": i.category, "ignore": i.ignored,
                           "parts": [p for p in ps if p["instance"] == i.id]} for i in f.instances]
    return parts, instances


def load_predictions(pred_root: Path, refs) -> tuple[dict, dict]:
    parts, instances = {}, {}
    for ref in refs:
        key = _frame_key(ref)
        f = pred_root / key / "prediction.json"
        if not f.is_file():
            raise PredictionError(f"{f} is missing (predict every frame of the split)")
        d = json.loads(f.read_text())
        ps = []
        for r in d["parts"]:
            b, j = r["box"], r["joint"]
            if r.get("category") not in CATEGORIES or j.get("type") not in JOINT_TYPES:
                raise PredictionError(f"{f}: part with category {r.get('category')!r} / joint type {j.get('type')!r}")
            ps.append({"frame": key, "score": float(r["score"]), "category": r["category"], "instance": r["instance"],
                       "type": JOINT_TYPES.index(j["type"]), "center": np.asarray(b["center"], float),
                       "rotation": np.asarray(b["rotation"], float), "size": np.asarray(b["size"], float),
                       "corners": _corners(b["center"], b["rotation"], b["size"]), "axis": np.asarray(j["axis"], float),
                       "origin": np.asarray(j["origin"], float), "state": float(j["state"]),
                       "state_max": float(j["state_max"]), "mesh_path": f.parent / r["mesh"] if r.get("mesh") else None})
        parts[key] = ps
        ids = sorted({p["instance"] for p in ps})
        instances[key] = [{"frame": key, "id": i, "category": next(p["category"] for p in ps if p["instance"] == i),
                           "score": float(np.mean([p["score"] for p in ps if p["instance"] == i])),
                           "parts": [p for p in ps if p["instance"] == i]} for i in ids]
    return parts, instances


def evaluate(data: str | Path, pred: str | Path, split: str = "test", frames: int | None = None,
             n_surface: int = 10000, n_volume: int = 100000, faces: int = 10000, progress: bool = True) -> dict:
    from datagen.io import Dataset

    ds = Dataset(data)
    refs = ds.frames(split)[:frames] if frames else ds.frames(split)
    if not refs:
        raise PredictionError(f"{data}: split {split!r} has no frames")
    gt_parts, gt_inst = load_ground_truth(ds, refs)
    pr_parts, pr_inst = load_predictions(Path(pred), refs)
    rng = np.random.default_rng(0)
    for table in (gt_parts, pr_parts):
        for ps in table.values():
            for p in ps:
                p["mesh_world"] = _placed(p["mesh_path"], p["center"], p["rotation"], p["size"]) if p["mesh_path"] else None
    geo = {}
    it = list(gt_inst.values()) + list(pr_inst.values())
    for insts in it:
        for ins in insts:
            geo[id(ins)] = _instance_geometry(ins["parts"], n_surface, faces, rng)
    cache = {}

    def shape_value(kind):
        def value(p, g):
            k = (id(p), id(g))
            if k not in cache:
                a, b = geo[id(p)], geo[id(g)]
                if a["points"] is None or b["points"] is None:
                    cache[k] = {"cd": float("inf"), "fscore": 0.0, "iou": 0.0}
                else:
                    diag = float(np.linalg.norm(b["hi"] - b["lo"]))
                    cd, f = chamfer_fscore(a["points"], b["points"], FSCORE_DISTANCE * diag)
                    cache[k] = {"cd": cd / diag, "fscore": f, "iou": _volume_iou(a, b, n_volume, rng)}
            return cache[k][kind]
        return value

    preds_i = [i for v in pr_inst.values() for i in v]
    results = {"frames": len(refs), "shape_map": {}, "shape_ap": {}, "part_map": {}, "part_ap": {}}
    for name, (kind, thr) in SHAPE_THRESHOLDS.items():
        aps, mean, _ = per_category_ap(preds_i, gt_inst, CATEGORIES, shape_value(kind), thr, kind != "cd")
        results["shape_map"][name], results["shape_ap"][name] = mean, aps
    preds_p = [p for v in pr_parts.values() for p in v]
    pairs70 = []
    for name, thr in PART_THRESHOLDS.items():
        aps, mean, pairs = per_category_ap(preds_p, gt_parts, CATEGORIES, mean_corner_distance, thr, False)
        results["part_map"][name], results["part_ap"][name] = mean, aps
        if name == "@70":
            pairs70 = pairs
    results["kinematics"] = kinematic_errors(pairs70)
    results["counts"] = {"gt_instances": sum(not i["ignore"] for v in gt_inst.values() for i in v),
                         "gt_parts": sum(not p["ignore"] for v in gt_parts.values() for p in v),
                         "pred_instances": len(preds_i), "pred_parts": len(preds_p)}
    return results


def _pct(v) -> str:
    return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{100 * v:.2f}"


def markdown(r: dict, name: str = "model") -> str:
    s = r["shape_map"]
    lines = ["## Shape mAP (paper Table 1)", "",
             "| | F-Score@80% | F-Score@90% | CD@5% | CD@1% | IoU@25% | IoU@50% |", "|---|---|---|---|---|---|---|",
             f"| {name} | " + " | ".join(_pct(s[k]) for k in SHAPE_THRESHOLDS) + " |", "",
             "### Per category (F-Score@80% / CD@5% / IoU@25%)", "", "| category | " + " | ".join(SHAPE_THRESHOLDS) + " |",
             "|---|" + "---|" * len(SHAPE_THRESHOLDS)]
    for c in CATEGORIES:
        if any(c in r["shape_ap"][k] for k in SHAPE_THRESHOLDS):
            lines.append(f"| {c} | " + " | ".join(_pct(r["shape_ap"][k].get(c)) for k in SHAPE_THRESHOLDS) + " |")
    p = r["part_map"]
    lines += ["", "## Part detection mAP (mean corner distance over the part's diameter)", "",
              "| | " + " | ".join(f"mAP{k}" for k in PART_THRESHOLDS) + " |", "|---|" + "---|" * len(PART_THRESHOLDS),
              f"| {name} | " + " | ".join(_pct(p[k]) for k in PART_THRESHOLDS) + " |"]
    k = r["kinematics"]

    def f(v, unit):
        return "–" if np.isnan(v) else f"{v:.2f}{unit}"

    lines += ["", "## Joint parameters of parts matched at 70% (paper Table 2)", "",
              "| | State ↓ | OE ↓ | MD ↓ | parts |", "|---|---|---|---|---|",
              f"| {name} | {f(k['state_revolute_deg'], '°')}/{f(k['state_prismatic_cm'], ' cm')} | {f(k['oe_deg'], '°')} | "
              f"{f(k['md_cm'], ' cm')} | {k['parts']} |", "",
              f"{r['frames']} frames; ground truth {r['counts']['gt_instances']} instances / {r['counts']['gt_parts']} parts "
              f"(not ignored); predicted {r['counts']['pred_instances']} instances / {r['counts']['pred_parts']} parts."]
    return "\n".join(lines) + "\n"


def cmd_predict(args) -> int:
    res = predict(args.data, args.out, args.split, args.checkpoint, oracle=args.oracle, vis=args.vis,
                  fusion=False if args.no_fusion else None, frames=args.frames, progress=not args.no_progress,
                  overrides=args.overrides)
    print(f"predicted {res['frames']} frames into {args.out} ({res['seconds_per_frame']:.2f} s/frame)")
    return 0


def cmd_eval(args) -> int:
    t = time.perf_counter()
    r = evaluate(args.data, args.pred, args.split, frames=args.frames)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    r["seconds_per_frame"] = (time.perf_counter() - t) / max(r["frames"], 1)
    _write(out / "metrics.json", r)
    text = markdown(r, args.name)
    (out / "metrics.md").write_text(text)
    print(text)
    print(f"wrote {out / 'metrics.json'} and {out / 'metrics.md'}")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("predict", help="predict parts for every frame of a split")
    p.add_argument("--checkpoint", help="a run's checkpoint.pt (not needed with --oracle)")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--out", required=True)
    p.add_argument("--oracle", action="store_true", help="write the ground truth as predictions (self-check)")
    p.add_argument("--no-fusion", action="store_true", help="one run, box NMS (w/o QO, PF, kIoU)")
    p.add_argument("--vis", action="store_true", help="a picture and a GLB per frame")
    p.add_argument("--frames", type=int, help="only the first N frames")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(fn=cmd_predict)
    e = sub.add_parser("eval", help="score predictions as the paper's tables")
    e.add_argument("--data", required=True)
    e.add_argument("--pred", required=True)
    e.add_argument("--split", default="test")
    e.add_argument("--out", required=True)
    e.add_argument("--frames", type=int)
    e.add_argument("--name", default="model", help="row label in the tables")
    e.set_defaults(fn=cmd_eval)
