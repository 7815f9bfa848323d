"""``refmodel predict``: prediction files (predictions.py) for every frame of a split.

The cloud of each frame is lifted from the foreground of ``data.mask``: the segmentation
model's mask (``predicted``, the paper's "Ours"), every valid depth pixel (``none``,
"Ours-BG") or the segmentation model's target, every object pixel (``gt``, an upper bound).
Each frame folder gets ``prediction.json`` (which names the source), the part meshes,
``mask.png``, the mask used, which ``refmodel eval`` scores against the ground truth, and
``proposals.npz``, every query's box before fusion (eval's recall of the raw proposals).
``oracle`` writes the ground truth itself (score 1, the dataset's own meshes): the self-check
of the evaluation path.
"""
from __future__ import annotations

import hashlib
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .config import JOINT_TYPES, RefConfig, with_overrides
from .predictions import (DONE_FILE, MASK_FILE, PredictionError, Provenance, frame_key, part_record, write_prediction,
                          write_proposals)


@dataclass(frozen=True)
class PredictOptions:
    split: str = "test"
    checkpoint: str | Path | None = None
    oracle: bool = False
    vis: bool = False
    fusion: bool | None = None  # None: the config's infer.fusion
    frames: int | None = None
    progress: bool = True
    overrides: tuple[str, ...] = ()
    mask: str | None = None  # None: the config's data.mask
    seg_checkpoint: str | Path | None = None  # default: <checkpoint folder>/seg/checkpoint.pt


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


def _models(opts: PredictOptions):
    """The detector and its config (the oracle: none, the default config), the segmentation model
    where the mask source is ``predicted``, and the mask the detector was trained on."""
    from .train import load_detector, load_segmenter

    overrides = list(opts.overrides) + ([f"data.mask={opts.mask}"] if opts.mask else [])
    if opts.oracle:
        model, cfg = None, with_overrides(RefConfig(), overrides + ([] if opts.mask else ["data.mask=gt"]))
        trained, trained_depth = None, None
    else:
        if opts.checkpoint is None:
            raise PredictionError("predict needs --checkpoint (or --oracle)")
        model, cfg = load_detector(opts.checkpoint)
        trained, trained_depth = cfg.data.mask, cfg.data.depth
        cfg = with_overrides(cfg, overrides)
        if cfg.model != model.cfg:
            raise PredictionError(f"overrides {list(opts.overrides)} change the model; only data.* and infer.* may "
                                  "differ from the checkpoint's config")
    seg = None
    if cfg.data.mask == "predicted":
        seg_ckpt = _seg_checkpoint(opts)
        if seg_ckpt is None or not Path(seg_ckpt).is_file():
            raise PredictionError(f"data.mask is predicted: pass --seg-checkpoint (refmodel train-seg; looked for "
                                  f"{seg_ckpt}), or --mask none / --mask gt")
        seg = load_segmenter(seg_ckpt)
    return model, cfg, seg, trained, trained_depth


def _seg_checkpoint(opts: PredictOptions) -> Path | None:
    """The segmentation model's checkpoint: given, or the one beside the detector's (train's seg/)."""
    if opts.seg_checkpoint:
        return Path(opts.seg_checkpoint)
    return Path(opts.checkpoint).parent / "seg" / "checkpoint.pt" if opts.checkpoint else None


def run_identity(opts: PredictOptions, cfg: RefConfig) -> str:
    """What makes a run's predictions: its checkpoints' bytes and the data and inference settings
    (eval refuses a folder whose frames name two). The same models and settings give the same id,
    so a run stopped and started again writes the files it would have."""
    h = hashlib.sha256()
    for path in (None if opts.oracle else opts.checkpoint,
                 _seg_checkpoint(opts) if cfg.data.mask == "predicted" else None):
        if path:
            with open(path, "rb") as f:  # streamed: a paper-sized checkpoint is hundreds of MB
                h.update(hashlib.file_digest(f, "sha256").digest())
        else:
            h.update(b"-")
    settings = {"oracle": opts.oracle, "fusion": opts.fusion, "infer": cfg.infer.model_dump(mode="json"),
                "data": cfg.data.model_dump(mode="json", exclude={"workers"})}  # loader processes change nothing
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _refuse_dataset_out(data: Path, out: Path) -> None:
    """Predictions mirror the dataset's frame folders: written into a dataset, each frame's
    prediction.json, mask.png and meshes would land among its own files."""
    from datagen.io import is_dataset

    from .frames import DataError

    if out.resolve() == data.resolve() or is_dataset(out):
        raise DataError(f"--out {out}: a dataset's folder; predictions go in a folder of their own")


def predict(data: str | Path, out: str | Path, opts: PredictOptions = PredictOptions()) -> dict:
    import torch

    from .data import FrameDataset, collate
    from .frames import test_mask
    from .segment import predict_mask

    out = Path(out)
    _refuse_dataset_out(Path(data), out)
    (out / DONE_FILE).unlink(missing_ok=True)  # predicted again: not done until every frame is
    model, cfg, seg, trained, trained_depth = _models(opts)
    source = cfg.data.mask
    used: dict[str, np.ndarray] = {}

    def predicted(frame, ref):
        used[frame_key(ref)] = predict_mask(seg, frame.rgb, frame.depth)
        return used[frame_key(ref)]

    ds = FrameDataset(data, opts.split, cfg, train=False, frames=opts.frames, masks=predicted if seg else None)
    prov = Provenance(source, trained or "unrecorded", run_identity(opts, cfg), ds.ds.info.get("config_hash"))
    gen = torch.Generator().manual_seed(cfg.seed)
    times = []
    it = range(len(ds))
    if opts.progress:
        from tqdm import tqdm

        it = tqdm(it, desc="predict", unit="frame", file=sys.stderr)
    for i in it:
        ref = ds.refs[i]
        fdir = out / ref.split / ref.scene / ref.frame
        fdir.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        if model is None:
            frame = ds.load(ref)
            records = _oracle_records(ds, frame, fdir)
            mask = test_mask(frame, source, predicted(frame, ref) if seg else None)
        else:
            sample = ds[i]
            records = _model_records(model, collate([sample]), cfg, gen, opts.fusion, fdir)
            frame = ds.load(ref)
            mask = test_mask(frame, source, used.pop(frame_key(ref), None))
        times.append(time.perf_counter() - t)
        _write_mask(fdir / MASK_FILE, mask)
        write_prediction(fdir, frame_key(ref), records, prov)
        if opts.vis:
            from .visualize import draw_prediction

            draw_prediction(frame, records, fdir)
    done = {"frames": len(ds), "seconds_per_frame": float(np.mean(times)) if times else 0.0, "mask": source}
    if "sensor" in (cfg.data.depth, trained_depth):
        done.update(depth=cfg.data.depth, trained_depth=trained_depth)
    write_done(out, done)
    return done


def write_done(out: Path, summary: dict) -> None:
    tmp = out / f".{DONE_FILE}.tmp"
    tmp.write_text(json.dumps(summary))
    tmp.replace(out / DONE_FILE)


def _oracle_records(ds, frame, fdir: Path) -> list[dict]:
    records = []
    for k, (p, mesh) in enumerate(oracle_parts(ds.ds, frame)):
        name = None
        if mesh is not None:
            name = f"part_{k:02d}.ply"
            shutil.copyfile(mesh, fdir / name)
        records.append(part_record(p, name))
    return records


def _model_records(model, batch: dict, cfg: RefConfig, gen, fusion: bool | None, fdir: Path) -> list[dict]:
    from .inference import detect, part_meshes, to_camera

    raw: list[dict] = []
    parts = detect(model, batch, cfg, gen, fusion, raw)
    part_meshes(model, batch, parts, cfg, gen)
    offset = batch["offset"][0].numpy()
    parts = to_camera(parts, offset)
    write_proposals(fdir, {"center": np.array([p["center"] for p in raw]).reshape(-1, 3) + offset,
                           "rotation": np.array([p["rotation"] for p in raw]).reshape(-1, 3, 3),
                           "size": np.array([p["size"] for p in raw]).reshape(-1, 3),
                           "score": np.array([p["score"] for p in raw])})
    records = []
    for k, p in enumerate(parts):
        name = None
        if p.get("mesh") is not None:
            name = f"part_{k:02d}.ply"
            p["mesh"].export(fdir / name)
        records.append(part_record(p, name))
    return records


def _write_mask(path: Path, mask: np.ndarray) -> None:
    from PIL import Image

    tmp = path.with_name(f".{path.name}.tmp")
    Image.fromarray(mask.astype(np.uint8) * 255).save(tmp, format="PNG")
    tmp.replace(path)
