"""Prediction files (docs/PREDICTIONS.md): written by ``refmodel predict`` or any other method,
read back -- and checked, since they may come from anywhere -- by ``refmodel eval``.

``read_prediction`` refuses a file that is not valid JSON, has another format version, or
names another frame than its folder's, holds a part with a missing key, a non-finite number,
a negative score, a size that is not positive, a joint axis of zero length, a box rotation that
is not a proper rotation, an unknown category or joint type, or a mesh file that is not there,
or two parts of one instance with different categories: one line naming the file, the part and
the key (``PredictionError``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.io import box_corners

from .config import CATEGORIES, JOINT_TYPES, MASK_SOURCES

PRED_FORMAT = "refmodel-prediction/1"
PREDICTION_FILE = "prediction.json"
MASK_FILE = "mask.png"  # the foreground the cloud was lifted from (predict writes it)
PROPOSALS_FILE = "proposals.npz"  # every query's box before fusion (optional): eval's recall of the raw proposals


class PredictionError(ValueError):
    """A prediction folder or file that cannot be scored; the message names the file, part and key."""


def frame_key(ref) -> str:
    return f"{ref.split}/{ref.scene}/{ref.frame}"


def part_record(p: dict, mesh_name: str | None) -> dict:
    """One part of prediction.json from a part dict (camera frame)."""
    return {"score": float(p["score"]), "category": p["category"], "instance": int(p["instance"]),
            "box": {"center": np.asarray(p["center"]).tolist(), "rotation": np.asarray(p["rotation"]).tolist(),
                    "size": np.asarray(p["size"]).tolist()},
            "joint": {"type": JOINT_TYPES[int(p["type"])], "axis": np.asarray(p["axis"]).tolist(),
                      "origin": np.asarray(p["origin"]).tolist(), "state": float(p["state"]),
                      "state_max": float(p["state_max"])},
            "mesh": mesh_name}


DONE_FILE = "predicted.json"  # written last: every frame of the split is predicted (a resumed fitness run skips it)


def read_depths(pred_root: Path) -> dict:
    """The depth the frames were predicted from and the one their model trained on (predicted.json;
    ``exact`` where it names none: predictions from before data.depth)."""
    try:
        d = json.loads((Path(pred_root) / DONE_FILE).read_text())
    except (OSError, ValueError):
        d = {}
    d = d if isinstance(d, dict) else {}
    return {"source": d.get("depth", "exact"), "trained": d.get("trained_depth") or d.get("depth", "exact")}


@dataclass(frozen=True)
class Provenance:
    """Where a frame's prediction comes from (docs/PREDICTIONS.md): the input's foreground
    (``mask``), the one the model was trained on (``trained``: "unrecorded" where a file does not
    say), the run that wrote it (``predicted_by``: refmodel predict's models and settings) and the
    dataset it read (``dataset``: its dataset.json's config_hash); None where not known. With them
    eval never scores two runs' frames, or another dataset's, as one."""
    mask: str
    trained: str = "unrecorded"
    predicted_by: str | None = None
    dataset: str | None = None


def write_prediction(folder: Path, key: str, records: list[dict], prov: Provenance) -> None:
    """prediction.json, written to a temporary name and renamed (never half a file)."""
    data = {"format": PRED_FORMAT, "frame": key, "mask": prov.mask, "parts": records}
    if prov.trained != "unrecorded":
        data["trained_mask"] = prov.trained
    for key_, value in (("predicted_by", prov.predicted_by), ("dataset", prov.dataset)):
        if value is not None:
            data[key_] = value
    tmp = folder / f".{PREDICTION_FILE}.tmp"
    tmp.write_text(json.dumps(data, indent=1))
    tmp.replace(folder / PREDICTION_FILE)


class _Part:
    """Reads one part record, failing with the file, the part index and the key."""

    def __init__(self, path: Path, index: int, record):
        self.path, self.index, self.record = path, index, record
        if not isinstance(record, dict):
            self.fail("", f"is a {type(record).__name__}, not an object")

    def fail(self, key: str, problem: str):
        raise PredictionError(f"{self.path}: part {self.index}" + (f": {key}" if key else "") + f" {problem}")

    def get(self, dotted: str):
        node = self.record
        for k in dotted.split("."):
            if not isinstance(node, dict) or k not in node:
                self.fail(dotted, "is missing")
            node = node[k]
        return node

    def number(self, dotted: str) -> float:
        v = self.get(dotted)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(dotted, f"is {json.dumps(v)}, not a finite number")
        return float(v)

    def array(self, dotted: str, shape: tuple) -> np.ndarray:
        v = self.get(dotted)
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            self.fail(dotted, f"is not an array of numbers ({json.dumps(v)[:60]})")
        if a.shape != shape:
            self.fail(dotted, f"has shape {list(a.shape)}, expected {list(shape)}")
        if not np.isfinite(a).all():
            self.fail(dotted, "holds a non-finite number")
        return a

    def choice(self, dotted: str, allowed) -> str:
        v = self.get(dotted)
        if v not in allowed:
            self.fail(dotted, f"is {json.dumps(v)}, expected one of {list(allowed)}")
        return v


def _read_part(path: Path, k: int, record) -> dict:
    r = _Part(path, k, record)
    score = r.number("score")
    if score < 0:  # a confidence for ranking: part fusion scales a cluster's up past 1 (the paper's KPF)
        r.fail("score", f"is {score}, negative")
    category = r.choice("category", CATEGORIES)
    instance = r.get("instance")
    if isinstance(instance, bool) or not isinstance(instance, int):
        r.fail("instance", f"is {json.dumps(instance)}, not an integer")
    c, R, s = r.array("box.center", (3,)), r.array("box.rotation", (3, 3)), r.array("box.size", (3,))
    if (s <= 0).any():
        r.fail("box.size", f"is {s.tolist()}: every side must be positive")
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-3) and abs(np.linalg.det(R) - 1) < 1e-3):
        r.fail("box.rotation", "is not a proper rotation (R^T R = I, det R = 1, within 1e-3)")
    jtype = r.choice("joint.type", JOINT_TYPES)
    axis, origin = r.array("joint.axis", (3,)), r.array("joint.origin", (3,))
    if jtype != "fixed" and np.linalg.norm(axis) < 1e-6:
        r.fail("joint.axis", f"is {axis.tolist()}: a {jtype} joint needs an axis of non-zero length")
    mesh = r.record.get("mesh")
    if mesh is not None:
        if not isinstance(mesh, str) or "/" in mesh or mesh.startswith("."):
            r.fail("mesh", f"is {json.dumps(mesh)}: a file name in the frame's folder or null")
        if not (path.parent / mesh).is_file():
            r.fail("mesh", f"names {mesh}, which is missing")
    return {"score": score, "category": category, "instance": instance, "type": JOINT_TYPES.index(jtype),
            "center": c, "rotation": R, "size": s, "corners": box_corners(c, R, s), "axis": axis, "origin": origin,
            "state": r.number("joint.state"), "state_max": r.number("joint.state_max"),
            "mesh_path": path.parent / mesh if mesh else None}


def _one_category_an_instance(path: Path, parts: list[dict]) -> None:
    """Eval names an instance by its parts' category and scores each part under it: a file whose
    instance mixes categories would be scored two ways at once."""
    first: dict[int, int] = {}
    for k, p in enumerate(parts):
        j = first.setdefault(p["instance"], k)
        if p["category"] != parts[j]["category"]:
            raise PredictionError(f"{path}: part {k}: category is {json.dumps(p['category'])} where part {j} of the same "
                                  f"instance {p['instance']} has {json.dumps(parts[j]['category'])} (an instance has one)")


@dataclass(frozen=True)
class FramePrediction:
    """One frame's prediction.json: its parts (camera frame) and where they come from."""
    parts: list[dict]
    prov: Provenance


def read_prediction(path: Path, frame: str | None = None) -> FramePrediction:
    """One frame's prediction (``FramePrediction``). ``frame``: the key of the frame whose folder
    holds the file, which its own ``frame`` must name where it has one (a file copied into another
    frame's folder would be scored against that frame)."""
    if not path.is_file():
        raise PredictionError(f"{path} is missing (predict every frame of the split)")
    try:
        d = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise PredictionError(f"{path}: not a text file") from None
    except json.JSONDecodeError as e:
        raise PredictionError(f"{path}: not valid JSON (line {e.lineno} column {e.colno}: {e.msg}; truncated?)") from None
    if not isinstance(d, dict):
        raise PredictionError(f"{path}: expected an object with 'format' and 'parts'")
    if d.get("format") != PRED_FORMAT:
        raise PredictionError(f"{path}: format is {json.dumps(d.get('format'))}, expected {json.dumps(PRED_FORMAT)}")
    if not isinstance(d.get("parts"), list):
        raise PredictionError(f"{path}: parts is missing or not a list")
    if frame is not None and "frame" in d and d["frame"] != frame:
        raise PredictionError(f"{path}: frame is {json.dumps(d['frame'])}, but the file is in {frame}'s folder")
    mask, trained = d.get("mask", "unrecorded"), d.get("trained_mask", "unrecorded")
    for key, value in (("mask", mask), ("trained_mask", trained)):
        if value not in (*MASK_SOURCES, "unrecorded"):
            raise PredictionError(f"{path}: {key} is {json.dumps(value)}, expected one of {list(MASK_SOURCES)}")
    for key in ("predicted_by", "dataset"):
        if d.get(key) is not None and not isinstance(d[key], str):
            raise PredictionError(f"{path}: {key} is {json.dumps(d[key])}, expected a string")
    parts = [_read_part(path, k, r) for k, r in enumerate(d["parts"])]
    _one_category_an_instance(path, parts)
    return FramePrediction(parts, Provenance(mask, trained, d.get("predicted_by"), d.get("dataset")))


def write_proposals(folder: Path, boxes: dict) -> None:
    """The raw proposals' boxes (``center`` (P, 3), ``rotation`` (P, 3, 3), ``size`` (P, 3),
    ``score`` (P,), camera frame) as proposals.npz, written whole or not at all."""
    tmp = folder / f".{PROPOSALS_FILE}.tmp.npz"
    np.savez_compressed(tmp, **{k: np.asarray(v, np.float32) for k, v in boxes.items()})
    tmp.replace(folder / PROPOSALS_FILE)


def read_proposals(path: Path) -> np.ndarray | None:
    """The corners (P, 8, 3) of a frame's raw proposals, None where the file is absent (other
    methods need not write it); PredictionError naming the file and key where it is damaged."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("center", "rotation", "size")}
    except KeyError as e:
        raise PredictionError(f"{path}: key {e} is missing") from None
    except (OSError, ValueError) as e:
        raise PredictionError(f"{path}: not a readable .npz ({e.__class__.__name__})") from None
    n = len(arrays["center"])
    for key, shape in (("center", (n, 3)), ("rotation", (n, 3, 3)), ("size", (n, 3))):
        if arrays[key].shape != shape or not np.isfinite(arrays[key]).all():
            raise PredictionError(f"{path}: {key} has shape {list(arrays[key].shape)} or a non-finite number, "
                                  f"expected {list(shape)}")
    return box_corners(arrays["center"], arrays["rotation"], arrays["size"])
