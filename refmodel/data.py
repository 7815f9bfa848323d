"""Training samples from a generated dataset, read through ``datagen.io`` only.

A sample is one frame: its depth lifted with K to a camera-frame point cloud of N_P points
with colour (and the depth's surface normal where ``model.point_features`` asks; only the
pixels of the frame's foreground mask, ``data.mask``), zero-centred, and every part of the
frame as a target: box (centre, rotation, size, 8 corners), joint (type, axis, revolute
origin, state, state_max), category, instance, occupancy samples
drawn from the part's ``occupancy.npz`` (half uniform, a quarter from each near-surface
sigma) and ``ignore`` for parts of ignored instances. Each sample draws from a random stream
keyed by (seed, epoch, frame index), so a seed gives the same batches whatever the number of
loader workers.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from datagen.io import Dataset, FileError, Frame, FrameRef, box_corners, load_occupancy

from .augment import color_jitter, dexnet_depth_noise, noisy_mask, rigid_scale
from .config import CATEGORIES, JOINT_TYPES, RefConfig
from .frames import DataError, load_frame_as, object_mask, open_split, test_mask


@lru_cache(maxsize=512)
def _occupancy(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        o = load_occupancy(path)
    except FileError as e:
        raise DataError(str(e)) from None
    return o.points.astype(np.float32), o.occupied, o.kind


def sample_occupancy(path: Path, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n samples of a part: n/2 uniform, n/4 from each near-surface sigma (the paper's split)."""
    pts, occ, kind = _occupancy(str(path))
    counts = [n // 2, n // 4, n - n // 2 - n // 4]
    pick = np.concatenate([rng.choice(np.flatnonzero(kind == k), c, replace=c > (kind == k).sum())
                           for k, c in enumerate(counts)])
    return pts[pick], occ[pick].astype(np.float32)


def frame_targets(frame: Frame) -> dict[str, np.ndarray]:
    """Every part of a frame as arrays (camera frame), ignored ones flagged."""
    inst = {i.id: i for i in frame.instances}
    rows = []
    for p in frame.parts:
        j = p.joint
        rows.append({"center": p.box.center, "rotation": p.box.rotation, "size": p.box.size,
                     "type": JOINT_TYPES.index(j.type), "axis": j.axis, "origin": j.origin if j.type == "revolute"
                     else p.box.center, "state": j.state, "state_max": j.state_max,
                     "category": CATEGORIES.index(inst[p.instance].category), "instance": p.instance,
                     "ignore": inst[p.instance].ignored})
    keys = ("center", "rotation", "size", "type", "axis", "origin", "state", "state_max", "category", "instance",
            "ignore")
    out = {k: np.asarray([r[k] for r in rows]) for k in keys} if rows else {}
    if not rows:
        out = {"center": np.zeros((0, 3)), "rotation": np.zeros((0, 3, 3)), "size": np.zeros((0, 3)),
               "type": np.zeros(0, int), "axis": np.zeros((0, 3)), "origin": np.zeros((0, 3)), "state": np.zeros(0),
               "state_max": np.zeros(0), "category": np.zeros(0, int), "instance": np.zeros(0, int),
               "ignore": np.zeros(0, bool)}
    return out


def transform(points: np.ndarray, t: dict, R: np.ndarray, k: float, pivot: np.ndarray) -> tuple[np.ndarray, dict]:
    """Points and targets under x -> k R (x - pivot): boxes, axes and origins follow; prismatic
    states scale with k, revolute ones do not."""
    t = dict(t)
    points = k * (points - pivot) @ R.T
    t["center"] = k * (t["center"] - pivot) @ R.T
    t["origin"] = k * (t["origin"] - pivot) @ R.T
    t["rotation"] = R[None] @ t["rotation"]
    t["axis"] = t["axis"] @ R.T
    t["size"] = t["size"] * k
    prismatic = t["type"] == JOINT_TYPES.index("prismatic")
    t["state"] = np.where(prismatic, t["state"] * k, t["state"])
    t["state_max"] = np.where(prismatic, t["state_max"] * k, t["state_max"])
    return points, t


class FrameDataset(torch.utils.data.Dataset):
    """``masks``: frame -> foreground (H, W) bool, the segmentation model's, for ``data.mask``
    predicted at test time (training lifts the noised ground-truth mask instead)."""

    def __init__(self, root: str | Path, split: str, cfg: RefConfig, train: bool = True, frames: int | None = None,
                 refs: list[FrameRef] | None = None, masks=None):
        self.ds, self.refs = open_split(root, split, frames) if refs is None else (Dataset(root), refs)
        self.cfg, self.train, self.epoch, self.masks = cfg, train, 0, masks
        if train and not any(Path(root).glob("assets/*/parts/*/occupancy.npz")):
            raise DataError(f"{root}: no occupancy samples (assets/*/parts/*/occupancy.npz); the shape decoder "
                            "trains on them: generate the dataset with its shapes")

    def __len__(self) -> int:
        return len(self.refs)

    def load(self, ref: FrameRef) -> Frame:
        return load_frame_as(self.ds, ref, self.cfg)

    def __getitem__(self, i: int) -> dict:
        d, aug = self.cfg.data, self.cfg.data.augment
        rng = np.random.default_rng([self.cfg.seed, self.epoch if self.train else 0, i])
        frame = self.load(self.refs[i])
        depth, factor = frame.depth, 1.0
        if self.train and aug.depth_noise:
            depth, factor = dexnet_depth_noise(depth, rng, aug.gamma_shape, aug.gp_sigma, aug.gp_rescale)
        mask = self.foreground(frame, i, rng)
        pts, pix = frame.lift(depth, mask)
        if len(pts) == 0:
            pts, pix = frame.lift(depth)  # nothing inside the mask: the whole frame
        pick = rng.choice(len(pts), d.points, replace=len(pts) < d.points)
        pts, pix = pts[pick], pix[pick]
        rgb = frame.rgb[pix[:, 0], pix[:, 1]].astype(np.float64) / 255.0
        if self.train and aug.color:
            rgb = color_jitter(rgb, rng)
        # the depth factor scales the lifted cloud about the camera centre: the targets with it
        _, t = transform(np.zeros((0, 3)), frame_targets(frame), np.eye(3), factor, np.zeros(3))
        if self.train:
            R, k = rigid_scale(rng, frame.up, aug.rotate_deg, aug.scale)
        else:
            R, k = np.eye(3), 1.0
        pivot = pts.mean(0)
        pts, t = transform(pts, t, R, k, pivot)  # zero-centred (about the cloud's centroid)
        features = rgb - 0.5
        if self.cfg.model.point_features == "rgb+normal":  # the normals turn with the cloud
            features = np.concatenate([features, frame.normals(depth)[pix[:, 0], pix[:, 1]] @ R.T], 1)
        t["corners"] = box_corners(t["center"], t["rotation"], t["size"])
        n_occ = d.occupancy_points
        occ_pts = np.zeros((len(t["type"]), n_occ, 3), np.float32)
        occ = np.zeros((len(t["type"]), n_occ), np.float32)
        has_occ = np.zeros(len(t["type"]), bool)
        for j, p in enumerate(frame.parts):
            path = self.ds.part_shape_path(p)
            if not t["ignore"][j] and path.exists():  # a part whose shape failed has none: no occupancy loss
                occ_pts[j], occ[j] = sample_occupancy(path, n_occ, rng)
                has_occ[j] = True
        t["occ_points"], t["occ"], t["has_occ"] = occ_pts, occ, has_occ
        return {"xyz": pts.astype(np.float32), "features": features.astype(np.float32), "targets": t,
                "offset": pivot.astype(np.float32), "scale": np.float32(k), "rotation": R.astype(np.float32),
                "index": i, "pixels": pix}


    def foreground(self, frame: Frame, i: int, rng: np.random.Generator) -> np.ndarray | None:
        """The pixels to lift (None: every valid depth pixel). Training: the segmentation model's
        target (``object_mask``) with the paper's mask noise (``none``: the whole frame); test:
        ``test_mask``."""
        source = self.cfg.data.mask
        if source == "none":
            return None
        if self.train:
            mask = object_mask(frame)
            return noisy_mask(mask, rng) if self.cfg.data.augment.mask_noise else mask
        if source == "predicted" and self.masks is None:
            raise DataError("data.mask is predicted but no segmentation model was given (--seg-checkpoint)")
        return test_mask(frame, source, self.masks(frame, self.refs[i]) if source == "predicted" else None)


def collate(samples: list[dict]) -> dict:
    """Stack clouds; keep targets a list of per-frame dicts of tensors (part counts vary)."""
    out = {"xyz": torch.from_numpy(np.stack([s["xyz"] for s in samples])),
           "features": torch.from_numpy(np.stack([s["features"] for s in samples])),
           "offset": torch.from_numpy(np.stack([s["offset"] for s in samples])),
           "scale": torch.tensor([float(s["scale"]) for s in samples]),
           "rotation": torch.from_numpy(np.stack([s["rotation"] for s in samples])),
           "index": torch.tensor([s["index"] for s in samples])}
    long_keys, bool_keys = ("type", "category", "instance"), ("ignore", "has_occ")
    out["targets"] = [{k: torch.as_tensor(v, dtype=torch.long if k in long_keys else torch.bool if k in bool_keys
                                          else torch.float32) for k, v in s["targets"].items()} for s in samples]
    return out


def to_device(batch: dict, device) -> dict:
    out = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items() if k != "targets"}
    if "targets" in batch:
        out["targets"] = [{k: v.to(device) for k, v in t.items()} for t in batch["targets"]]
    return out


class SegmentDataset(torch.utils.data.Dataset):
    """Frames for the segmentation model: the network input (RGB + depth with the paper's depth
    noise in training, random horizontal flips) and its target, ``object_mask`` (every object
    pixel, ignored instances included), as the fraction of each input pixel it covers."""

    def __init__(self, root: str | Path, split: str, cfg: RefConfig, train: bool = True, frames: int | None = None):
        self.ds, self.refs = open_split(root, split, frames)
        self.cfg, self.train, self.epoch = cfg, train, 0

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, i: int) -> dict:
        from .segment import network_input

        sc, aug = self.cfg.segment, self.cfg.data.augment
        rng = np.random.default_rng([self.cfg.seed, 1, self.epoch if self.train else 0, i])
        frame = load_frame_as(self.ds, self.refs[i], self.cfg)
        depth, rgb, fg = frame.depth, frame.rgb, object_mask(frame).astype(np.float32)
        if self.train and aug.depth_noise:
            depth, _ = dexnet_depth_noise(depth, rng, aug.gamma_shape, aug.gp_sigma, aug.gp_rescale)
        if self.train and sc.flip and rng.random() < 0.5:
            depth, rgb, fg = depth[:, ::-1], rgb[:, ::-1], fg[:, ::-1]
        x = network_input(np.ascontiguousarray(rgb), np.ascontiguousarray(depth), sc)
        target = torch.nn.functional.interpolate(torch.from_numpy(np.ascontiguousarray(fg))[None, None],
                                                 size=x.shape[1:], mode="area")[0]
        return {"image": torch.from_numpy(x), "target": target, "index": i}


def collate_images(samples: list[dict]) -> dict:
    return {"image": torch.stack([s["image"] for s in samples]), "target": torch.stack([s["target"] for s in samples]),
            "index": torch.tensor([s["index"] for s in samples])}
