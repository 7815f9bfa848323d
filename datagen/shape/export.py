"""Export shape ground truth into a dataset: ``assets/<asset_id>/`` for every asset in use."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from ..assets.library import asset_roots, load_entry
from ..assets.manifest import Manifest
from ..config import Config
from ..fileio import read_json, write_json
from ..layout import SCENE_FILE, asset_dir, asset_part_dir, iter_scenes
from .cache import asset_parts, fill_cache


def used_assets(out: Path) -> dict[str, tuple[str, bool, str]]:
    """asset id -> (model id, flip, split) for every instance of every finished scene."""
    found = {}
    for split, sc in iter_scenes(out):
        if (sc / SCENE_FILE).exists():
            for inst in read_json(sc / SCENE_FILE)["instances"]:
                found[inst["asset"]] = (inst["model"], bool(inst["flip"]), split)
    return found


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def export_assets(cfg: Config, man: Manifest, out: Path, progress: bool = True, executor=None) -> dict:
    """Write ``assets/<asset_id>/`` (asset.json and part shapes) for every asset in use."""
    used = used_assets(out)
    roots = asset_roots(cfg, man).with_dataset(out)
    todo = sorted({(m, f) for m, f, _ in used.values()})
    built = fill_cache(cfg, man, todo, progress, executor=executor)
    report = {"assets": len(used), "errors": []}
    for aid, (model_id, flip, split) in sorted(used.items()):
        path, err = built[(model_id, flip)]
        dst = asset_dir(out, aid)
        if err:
            report["errors"].append({"asset": aid, "error": roots.redact(err)})
            continue
        info = read_json(Path(path) / "info.json")
        model = load_entry(man, model_id, cfg)
        entry = man.get(model_id)
        parts = []
        for p, s in zip(asset_parts(model, flip), info["parts"]):
            rec = {"index": p.index, "name": p.name, "links": model.parts[p.index].links,
                   "joint": {"type": p.joint_type, "axis": p.axis, "origin": p.origin, "state_max": p.state_max},
                   "box_closed": {"center": p.box_center, "size": p.box_size}}
            if "error" in s:
                rec["shape_error"] = roots.redact(s["error"])
                report["errors"].append({"asset": aid, "part": p.index, "error": roots.redact(s["error"])})
            else:
                for name in ("watertight.ply", "occupancy.npz"):
                    _link_or_copy(Path(path) / "parts" / str(p.index) / name, asset_part_dir(out, aid, p.index) / name)
                rec.update(watertight=f"parts/{p.index}/watertight.ply", occupancy=f"parts/{p.index}/occupancy.npz",
                           faces=s["faces"])
            parts.append(rec)
        dst.mkdir(parents=True, exist_ok=True)
        write_json(dst / "asset.json", {
            "id": aid, "model": model_id, "category": model.category, "source": model.source, "split": entry.split,
            "flip": flip, "checksum": model.checksum, "model_path": roots.ref(man.model_dir(entry)),
            "shape_key": info["key"], "shape_settings": info["settings"], "frozen": model.frozen, "parts": parts})
    return report
