"""``datagen generate``: scenes -> renders -> frames, then assets -> shapes, then dataset.json.

Work is split into scene jobs keyed by (split, scene index); a job's content depends on
nothing else, so any number of workers in any order give the same dataset. Each scene
is written to a temp folder and renamed into place when complete; ``resume`` skips
finished scenes and removes temp folders a killed run left behind.
"""
from __future__ import annotations

import json
import logging
import multiprocessing as mp
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from . import __version__
from .assets.library import asset_roots, resolve_manifest
from .assets.lighting import hdr_pool
from .assets.manifest import Manifest
from .assets.model import AssetError
from .config import Config
from .roots import Roots
from .export.writer import finish_scene, write_frame
from .scene.sample import SceneFailed, sample_scene
from .faults import checkpoint
from .fileio import read_json, write_json
from .layout import (CHECK_FILE, DATASET_FILE, FRAME_FILES, SCENE_FILE, SPLITS, clean_stale_tmp, scene_dir,
                     scene_tmp_dir, scenes, frames)
from .scene.spec import SceneSpec

log = logging.getLogger("datagen")


# 2: OpenCV pixel centres (K's principal point ((W-1)/2, (H-1)/2)), depth channel Y, files
# as root references; datagen.io reads 1 and 2.
DATASET_FORMAT = "datagen-dataset/2"


class OutputExists(RuntimeError):
    pass


@dataclass
class SceneResult:
    split: str
    index: int
    frames: int = 0
    error: str = ""
    timings: dict = field(default_factory=dict)
    cameras_sampled: int = 0
    skipped_models: dict = field(default_factory=dict)
    check: dict | None = None


def check_written_scene(tmp: Path, final: Path, hfov_deg: float, roots: Roots) -> dict:
    """``validate --deep`` of a scene before it is moved into place; the result goes to check.json."""
    from .validate.checks import Report, check_scene

    rep = Report()
    check_scene(tmp, rep, None, True, hfov_deg, roots)
    d = rep.deep
    result = {"ok": rep.ok, "errors": [e.replace(str(tmp), str(final.name)) for e in rep.errors],
              "frames": {k.rsplit("/", 1)[1]: {"depth_median_mm": a, "part_agreement": b}
                         for k, a, b in zip(d["frame_keys"], d["depth_median_mm"], d["part_agreement"])}}
    failed = {e.split(":", 1)[0].rsplit("/", 1)[-1] for e in result["errors"]}
    for fid, f in result["frames"].items():
        f["ok"] = fid not in failed
    write_json(tmp / CHECK_FILE, result)
    return result


def scene_complete(folder: Path) -> bool:
    """A scene folder counts as done when its scene.json lists frames whose files all exist."""
    f = folder / SCENE_FILE
    if not f.exists():
        return False
    try:
        spec = read_json(f)
    except json.JSONDecodeError:
        return False
    return all((folder / c["id"] / name).exists() for c in spec["cameras"] for name in FRAME_FILES)


class _Worker:
    """Per-process state: the manifest, HDR pools and one Blender session."""

    def __init__(self, cfg: Config, man: Manifest, pools: dict, out: Path, check: bool = False):
        self.cfg, self.man, self.pools, self.out, self.check = cfg, man, pools, out, check
        self.roots = asset_roots(cfg, man).with_dataset(out)
        self.session = None

    def run(self, split: str, index: int) -> SceneResult:
        res = SceneResult(split, index)
        t0 = time.perf_counter()
        try:
            spec = sample_scene(self.cfg, self.man, split, index, self.pools[split], res.timings)
        except (SceneFailed, AssetError) as e:
            res.error = str(e)
            return res
        res.timings["scene"] = time.perf_counter() - t0
        res.cameras_sampled = spec.log["cameras_sampled"]
        res.skipped_models = spec.log["skipped_models"]
        self.render_scene(spec, res)
        return res

    def render_scene(self, spec: SceneSpec, res: SceneResult) -> None:
        from .render.blender import BlenderSession

        if self.session is None:
            self.session = BlenderSession(self.cfg.render.device, self.cfg.render.threads)
        split_dir = self.out / spec.split
        split_dir.mkdir(parents=True, exist_ok=True)
        tmp = scene_tmp_dir(split_dir, spec.scene_id)
        tmp.mkdir(parents=True, exist_ok=True)
        spec.log["device"] = None
        self.session.build(spec)
        spec.log["device"] = self.session.device
        res.timings["build"] = self.session.build_seconds
        res.timings["render"] = 0.0
        res.timings["export"] = 0.0
        for cam in spec.cameras:
            fr = self.session.render(cam)
            res.timings["render"] += fr.render_seconds
            t = time.perf_counter()
            write_frame(tmp / cam.id, spec, cam, fr.rgb, fr.depth, fr.part, self.cfg.render.depth_mm_png)
            res.timings["export"] += time.perf_counter() - t
            res.frames += 1
        spec.write(tmp / SCENE_FILE, self.roots)
        if self.check:
            t = time.perf_counter()
            res.check = check_written_scene(tmp, split_dir / spec.scene_id, self.cfg.camera.hfov_deg, self.roots)
            res.timings["check"] = time.perf_counter() - t
        finish_scene(tmp, split_dir / spec.scene_id)
        checkpoint("scene_done")


_WORKER: _Worker | None = None


def _init_worker(cfg_json: str, man_json: str, pools: dict, out: str, check: bool) -> None:
    global _WORKER
    from .native import drop_inherited_blender_paths

    drop_inherited_blender_paths()
    logging.getLogger("bpy").setLevel(logging.WARNING)
    _WORKER = _Worker(Config.model_validate_json(cfg_json), Manifest.from_json(json.loads(man_json)), pools, Path(out), check)


def _run_job(job) -> SceneResult:
    split, index = job
    try:
        return _WORKER.run(split, index)
    except Exception as e:  # a crash in one scene must not take the run down
        return SceneResult(split, index, error=f"{e.__class__.__name__}: {e}\n{traceback.format_exc(limit=4)}")


def hdr_pools(cfg: Config, splits) -> dict[str, list[dict]]:
    """The HDR maps each split may use (generated into the cache on first use)."""
    return {s: hdr_pool(s, cfg.lighting.hdr_dir, cfg.lighting.pool[s], cfg.resolved_cache_dir(), cfg.lighting.resolution,
                        cfg.assets.test_fraction) for s in splits}


def generate_scene(cfg: Config, split: str, index: int, out: Path) -> Path:
    """Sample, render and write one scene of the config into ``out`` (no shapes, no
    dataset.json); returns its folder. For looking at one scene (``debug-scene``)."""
    man = resolve_manifest(cfg, progress=False)
    res = _Worker(cfg, man, hdr_pools(cfg, [split]), Path(out)).run(split, index)
    if res.error:
        raise SceneFailed(f"{split} scene {index}: {res.error}")
    return scene_dir(out, split, index)


def plan_jobs(cfg: Config, out: Path, splits: list[str], resume: bool) -> tuple[list, int]:
    jobs, done = [], 0
    for split in splits:
        n = cfg.splits[split].scenes
        for i in range(n):
            if resume and scene_complete(scene_dir(out, split, i)):
                done += 1
                continue
            jobs.append((split, i))
    return jobs, done


def existing_scenes(out: Path) -> bool:
    return any(scenes(out, s) for s in SPLITS)


def generate(cfg: Config, out: str | Path, splits: list[str] | None = None, resume: bool = False,
             progress: bool = True, shapes: bool = True, check: bool = False) -> dict:
    """Generate the configured scenes into ``out``; ``check`` runs ``validate --deep`` on each
    scene as it is finished (``check.json`` beside its ``scene.json``)."""
    out = Path(out)
    splits = splits or [s for s in SPLITS if s in cfg.splits]
    for s in splits:
        if s not in cfg.splits:
            raise ValueError(f"split {s!r} is not in the config's splits {sorted(cfg.splits)}")
    if not resume and existing_scenes(out):
        raise OutputExists(f"{out} already holds scenes; pass --resume to continue it or choose a new --out")
    out.mkdir(parents=True, exist_ok=True)
    for s in splits:
        n = clean_stale_tmp(out / s)
        if n:
            log.info("removed %d unfinished scene folders from an interrupted run in %s", n, out / s)
    t_start = time.perf_counter()
    man = resolve_manifest(cfg, progress=progress)
    pools = hdr_pools(cfg, splits)
    from .scene.sample import available_categories

    missing = {s: [c for c in cfg.assets.categories if c not in available_categories(cfg, man, s)] for s in splits}
    for s, cats in missing.items():
        if cats:
            log.warning("split %s: no %s models in the %s source; left out of sampling", s, ", ".join(cats), man.source)
    jobs, done = plan_jobs(cfg, out, splits, resume)
    results: list[SceneResult] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="scenes", unit="scene", file=sys.stderr)
    if cfg.workers <= 1 or len(jobs) <= 1:
        global _WORKER
        _WORKER = _Worker(cfg, man, pools, out, check)
        for job in jobs:
            results.append(_run_job(job))
            if bar:
                bar.update(1)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(min(cfg.workers, len(jobs)), initializer=_init_worker,
                      initargs=(cfg.model_dump_json(), json.dumps(man.to_json()), pools, str(out), check)) as pool:
            for r in pool.imap_unordered(_run_job, jobs):
                results.append(r)
                if bar:
                    bar.update(1)
    if bar:
        bar.close()
    failures = [{"split": r.split, "scene": f"{r.index:06d}", "error": r.error} for r in results if r.error]
    for f in failures:
        log.warning("scene %s/%s skipped: %s", f["split"], f["scene"], f["error"].splitlines()[0])
        log.debug("%s", f["error"])
    for s in splits:
        clean_stale_tmp(out / s)  # scenes that failed half-way
    skipped_models = {}
    for r in results:
        skipped_models.update(r.skipped_models)
    asset_report = {}
    t_shapes = time.perf_counter()
    if shapes:
        from .shape.export import export_assets

        asset_report = export_assets(cfg, man, out, progress=progress)
    t_shapes = time.perf_counter() - t_shapes
    summary = write_dataset_json(cfg, out, man, failures, asset_report, missing, skipped_models, pools)
    summary["wall_seconds"] = time.perf_counter() - t_start
    summary["timings"] = _timing_summary(results)
    summary["timings"]["shapes_seconds"] = t_shapes
    summary["resumed_scenes"] = done
    checked = [r.check for r in results if r.check is not None]
    if check:
        summary["check"] = {"scenes": len(checked), "frames": sum(len(c["frames"]) for c in checked),
                            "failed_frames": sum(not f["ok"] for c in checked for f in c["frames"].values()),
                            "errors": [e for c in checked for e in c["errors"]]}
    return summary


def _timing_summary(results: list[SceneResult]) -> dict:
    keys = ("scene", "placement", "cameras", "build", "render", "export")
    tot = {k: sum(r.timings.get(k, 0.0) for r in results) for k in keys}
    frames = sum(r.frames for r in results)
    return {"frames": frames, "scenes": len(results), **{f"{k}_seconds": v for k, v in tot.items()}}


def count_dataset(out: Path) -> dict:
    splits = {}
    for s in SPLITS:
        found = scenes(out, s)
        if found:
            splits[s] = {"scenes": len(found), "frames": sum(len(frames(sc)) for sc in found)}
    return splits


def write_dataset_json(cfg: Config, out: Path, man: Manifest, failures: list, asset_report: dict,
                       missing: dict, skipped_models: dict, pools: dict) -> dict:
    """dataset.json: no absolute path in it (roots.py); error texts name files by root."""
    roots = asset_roots(cfg, man).with_dataset(out)
    prev = {}
    if (out / DATASET_FILE).exists():
        try:
            prev = read_json(out / DATASET_FILE)
        except json.JSONDecodeError:
            prev = {}
    old_fail = {(f["split"], f["scene"]): f for f in prev.get("skipped_scenes", [])}
    for f in failures:
        old_fail[(f["split"], f["scene"])] = {**f, "error": roots.redact(f["error"].splitlines()[0])}
    done = {(s, d.name) for s in SPLITS for d in scenes(out, s)}
    skipped = [f for k, f in sorted(old_fail.items()) if k not in done]
    data = {
        "format": DATASET_FORMAT,
        "name": cfg.name,
        "generator": {"name": "datagen", "version": __version__},
        "seed": cfg.seed,
        "config": cfg.portable_json(),
        "assets": {"source": man.source, "root": roots.ref(man.root), "models": len(man.models),
                   "skipped_models": [{**m, "reason": roots.redact(m["reason"])} for m in man.skipped]
                   + [{"model": k, "reason": roots.redact(v)} for k, v in sorted(skipped_models.items())],
                   "missing_categories": missing},
        "lighting": {s: [{"id": e.id, "path": roots.ref(e.path), "kind": e.kind} for e in p]
                     for s, p in pools.items()},
        "splits": count_dataset(out),
        "skipped_scenes": skipped,
        "shapes": asset_report,
    }
    checkpoint("dataset_json")
    write_json(out / DATASET_FILE, data)
    return data
