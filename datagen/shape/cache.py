"""The shape cache: watertight part meshes and occupancy samples, computed once per asset.

The key hashes the model's content checksum, the flip, and every shape setting, so a
second run (or another dataset using the same assets) computes nothing. The decimation
budget is shared between an asset's parts by surface area, so an instance totals about
``faces_per_instance`` faces. An entry appears only when whole (written in a temporary
folder and renamed).
"""
from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import logging
import multiprocessing as mp
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from ..articulation.instance import make_instance
from ..assets.library import load_entry
from ..assets.manifest import Manifest
from ..assets.model import ArticulatedModel, AssetError, load_pieces
from ..config import Config, ShapeConfig
from ..faults import checkpoint
from ..fileio import atomic_dir, clean_dead_tmp, read_json, tree_checksums, write_json
from ..seeding import rng as make_rng
from ..stopping import as_worker, end_holders
from .occupancy import OccupancySampler, decimate, write_occupancy
from .watertight import ShapeError, is_closed_volume, make_watertight

log = logging.getLogger("datagen")

SHAPE_VERSION = 5  # 5: info.json records every file's checksum; 4: occupancy kind, loc, scale


def shape_key(model: ArticulatedModel, flip: bool, sc: ShapeConfig) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"v": SHAPE_VERSION, "model": model.checksum, "flip": bool(flip),
                         "parts": [p.links for p in model.parts], "shape": sc.model_dump()}, sort_keys=True).encode())
    return h.hexdigest()


def asset_parts(model: ArticulatedModel, flip: bool):
    """The asset's parts (flip applied, natural size, closed) as instance PartSpecs."""
    return make_instance(model, flip, np.ones(3)).parts


def part_pieces(part) -> list[trimesh.Trimesh]:
    """The part's surface as pieces (one per OBJ object) in the asset frame, closed state."""
    out = []
    for v in part.visuals:
        T = np.asarray(v.object_from_mesh)
        out += [p.copy().apply_transform(T) for p in load_pieces(v.mesh)]
    return out


def to_normalized(mesh: trimesh.Trimesh, center, size) -> trimesh.Trimesh:
    m = mesh.copy()
    m.apply_translation(-np.asarray(center))
    m.apply_transform(np.diag(list(1.0 / np.asarray(size)) + [1.0]))
    return m


def face_budget(meshes: list[trimesh.Trimesh], sizes, total: int, floor: int = 200) -> list[int]:
    """Faces per part, shared by each part's metric surface area."""
    areas = np.array([m.copy().apply_transform(np.diag(list(s) + [1.0])).area for m, s in zip(meshes, sizes)])
    share = areas / areas.sum() if areas.sum() > 0 else np.full(len(areas), 1 / len(areas))
    return [max(floor, int(round(total * a))) for a in share]


def build_asset_shapes(model: ArticulatedModel, flip: bool, sc: ShapeConfig, cache_dir: Path) -> Path:
    """Compute (or find) the asset's shapes; returns the cache folder."""
    key = shape_key(model, flip, sc)
    final = cache_dir / "shapes" / key[:2] / key
    if (final / "info.json").exists():
        if entry_is_whole(final):
            return final
        log.warning("shape cache entry %s is damaged (checksums differ): rebuilding it", final)
        shutil.rmtree(final, ignore_errors=True)
    aid = f"{model.model_id}-flip" if flip else model.model_id
    parts = asset_parts(model, flip)
    info = {"asset": aid, "key": key, "settings": sc.model_dump(), "parts": []}
    built = _Built()
    for p in parts:
        t = time.perf_counter()
        where = f"{aid} part {p.index} ({p.name})"
        try:
            built.pieces[p.index] = [to_normalized(m, p.box_center, p.box_size) for m in part_pieces(p)]
            built.watertight[p.index] = make_watertight(built.pieces[p.index], sc.method, sc.resolution, sc.padding,
                                                        where, alpha=sc.alpha, offset=sc.offset)
        except (ShapeError, AssetError) as e:
            built.errors[p.index] = str(e)
        built.seconds[p.index] = time.perf_counter() - t
    ok = [p for p in parts if p.index in built.watertight]
    if ok:
        built.budget = dict(zip([p.index for p in ok], face_budget([built.watertight[p.index] for p in ok],
                                                                   [p.box_size for p in ok], sc.faces_per_instance)))
    with atomic_dir(final) as tmp:
        _write_parts(tmp, parts, built, sc, aid, info)
        info["files"] = tree_checksums(tmp)
        write_json(tmp / "info.json", info)
        checkpoint("shape_asset")
    return final


def entry_is_whole(folder: Path) -> bool:
    """Whether a cache entry's files are those its info.json recorded (a killed worker or a full
    disk can leave one truncated)."""
    try:
        recorded = read_json(folder / "info.json").get("files")
    except (OSError, ValueError):
        return False
    return recorded is not None and tree_checksums(folder, skip=("info.json",)) == recorded


@dataclass
class _Built:
    """An asset's parts on the way to the cache, by part index: pieces in normalized part space,
    the watertight mesh or the error, seconds so far, face budget."""

    pieces: dict = field(default_factory=dict)
    watertight: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    budget: dict = field(default_factory=dict)


def _write_parts(tmp: Path, parts, built: _Built, sc: ShapeConfig, aid: str, info: dict) -> None:
    """Decimate, export and sample every part that has a watertight mesh; record each in info."""
    watertight, errors, timings, pieces, budget = built.watertight, built.errors, built.seconds, built.pieces, built.budget
    for p in parts:
        entry = {"index": p.index, "name": p.name}
        if p.index in errors:
            entry["error"] = errors[p.index]
            info["parts"].append(entry)
            continue
        t = time.perf_counter()
        d = tmp / "parts" / str(p.index)
        d.mkdir(parents=True, exist_ok=True)
        try:
            m = decimate(watertight[p.index], budget[p.index], f"{aid} part {p.index}")
            if len(m.faces) > 1.5 * budget[p.index] and sc.method == "flood_fill":
                # sheets one voxel thin stop the decimation early: thicken them and retry
                w = make_watertight(pieces[p.index], sc.method, sc.resolution, sc.padding, thicken=True)
                m2 = decimate(w, budget[p.index], f"{aid} part {p.index}")
                if len(m2.faces) < len(m.faces):
                    m, entry["thickened"] = m2, True
        except ShapeError as e:
            entry["error"] = str(e)
            info["parts"].append(entry)
            continue
        m.export(d / "watertight.ply")
        sampler = OccupancySampler(m, sc.surface_sigmas)
        pts, occ = sampler.sample(sc.occupancy_points, make_rng(0, "shape", aid, p.index))
        write_occupancy(d / "occupancy.npz", pts, occ, p.box_center, p.box_size, sc.surface_sigmas)
        entry.update(faces=int(len(m.faces)), watertight=bool(is_closed_volume(m)), inside_fraction=float(occ.mean()),
                     seconds=timings[p.index] + time.perf_counter() - t)
        info["parts"].append(entry)


def _job(args):
    from ..native import drop_inherited_blender_paths

    drop_inherited_blender_paths()
    cfg_json, man_json, model_id, flip = args
    cfg = Config.model_validate_json(cfg_json)
    man = Manifest.from_json(json.loads(man_json))
    try:
        model = load_entry(man, model_id, cfg)
        return model_id, flip, str(build_asset_shapes(model, flip, cfg.shape, cfg.resolved_cache_dir())), ""
    except OSError as e:
        if e.errno == errno.ENOSPC:  # a full disk stops the run; it is not the model's fault
            raise
        return model_id, flip, "", f"{e.__class__.__name__}: {e}"
    except Exception as e:
        return model_id, flip, "", f"{e.__class__.__name__}: {e}"


def fill_cache(cfg: Config, man: Manifest, assets: list[tuple[str, bool]], progress: bool = True,
               workers: int | None = None, executor=None) -> dict[tuple[str, bool], tuple[str, str]]:
    """Build the shapes of ``assets`` (model id, flip) in parallel -- as tasks of ``executor``
    when it has its own workers (Ray) -- and return each one's cache folder or error."""
    workers = workers or cfg.workers
    jobs = [(cfg.model_dump_json(), json.dumps(man.to_json()), m, f) for m, f in assets]
    if executor is not None and getattr(executor, "name", "local") != "local" and jobs:
        return {(m, f): (path, err) for m, f, path, err in executor.map_tasks(_job, jobs)}
    results = {}
    with contextlib.ExitStack() as stack:
        bar = None
        if progress and jobs:
            from tqdm import tqdm

            bar = stack.enter_context(tqdm(total=len(jobs), desc="shapes", unit="asset", file=sys.stderr))
        if workers <= 1 or len(jobs) <= 1:
            it = map(_job, jobs)
        else:  # the pool is terminated when the block is left early (an error, a stop signal)
            stack.callback(clean_dead_tmp, stop=end_holders)  # then its killed workers' temp folders go
            pool = stack.enter_context(mp.get_context("spawn").Pool(min(workers, len(jobs)), initializer=as_worker))
            it = pool.imap_unordered(_job, jobs)
        for model_id, flip, path, err in it:
            results[(model_id, flip)] = (path, err)
            if bar:
                bar.update(1)
    return results


