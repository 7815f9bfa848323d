"""``datagen validate``: re-check a dataset on disk against its contract.

Structural checks (every frame): every file exists and decodes with the right dtype and
shape; mask ids match frame.json; pixel counts match the masks; rotations are proper;
joint axes are unit; 0 <= state <= state_max; assets referenced by parts exist.

Deep checks (``--deep``) recompute labels another way -- by ray casting the posed part
meshes and room from scene.json with embree -- and compare: (1) depth, median absolute
error on object pixels < 1 mm; (2) part ids, >= 99% agreement on object pixels;
(3) pixels of non-ignored parts, lifted with depth and K, inside their part's box for
>= 98% of each part's pixels; (4) K agrees with the configured field of view.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..categories import FRAME_JOINT_TYPES as JOINT_TYPES
from ..fileio import FileError, JsonFileError, read_depth_exr, read_json_object, read_png, read_problem
from ..geometry import backproject, is_rotation, points_in_box
from ..layout import DATASET_FILE, FRAME_FILES, LISTS, SCENE_FILE, iter_scenes, scene_frame_names
from ..layout import frames as frames_of
from ..roots import RootError, Roots
from .report import FrameCheck, Report


def _rigid_ok(T) -> bool:
    T = np.asarray(T, dtype=np.float64)
    return T.shape == (4, 4) and is_rotation(T[:3, :3]) and np.allclose(T[3], [0, 0, 0, 1])


def check_frame_json(meta: dict, where, rep: Report) -> bool:
    try:
        cam = meta["camera"]
        K = np.asarray(cam["K"], dtype=np.float64)
        W, H = int(cam["width"]), int(cam["height"])
        if K.shape != (3, 3) or not np.allclose(K[2], [0, 0, 1]) or K[0, 1] != 0:
            rep.fail(where, f"camera.K is not a pinhole matrix: {K.tolist()}")
        if not _rigid_ok(cam["world_from_camera"]):
            rep.fail(where, "camera.world_from_camera is not a rigid transform with a proper rotation")
        part_ids = {p["id"] for p in meta["parts"]}
        for inst in meta["instances"]:
            for k in ("id", "category", "asset", "flip", "scale", "visible_fraction", "truncated_fraction", "ignored", "parts"):
                if k not in inst:
                    rep.fail(where, f"instance {inst.get('id')}: missing key '{k}'")
            for pid in inst.get("parts", []):
                if pid not in part_ids:
                    rep.fail(where, f"instance {inst.get('id')}: part {pid} is not in parts")
            for k in ("visible_fraction", "truncated_fraction"):
                if k in inst and not 0.0 <= inst[k] <= 1.0:
                    rep.fail(where, f"instance {inst['id']}: {k} = {inst[k]} is outside [0, 1]")
        inst_ids = {i["id"] for i in meta["instances"]}
        for p in meta["parts"]:
            pw = f"{where} part {p.get('id')}"
            for k in ("id", "instance", "name", "box", "box_closed", "joint", "asset"):
                if k not in p:
                    rep.fail(pw, f"missing key '{k}'")
                    return False
            if p["instance"] not in inst_ids:
                rep.fail(pw, f"instance {p['instance']} does not exist")
            for bk in ("box", "box_closed"):
                b = p[bk]
                if not is_rotation(np.asarray(b["rotation"])):
                    rep.fail(pw, f"{bk}.rotation is not a proper rotation")
                if np.any(np.asarray(b["size"]) <= 0):
                    rep.fail(pw, f"{bk}.size {b['size']} is not positive")
            j = p["joint"]
            if j["type"] not in JOINT_TYPES:
                rep.fail(pw, f"joint.type {j['type']!r} is not one of {JOINT_TYPES}")
            if j["type"] != "fixed" and abs(np.linalg.norm(j["axis"]) - 1.0) > 1e-5:
                rep.fail(pw, f"joint.axis {j['axis']} is not a unit vector")
            if not (0.0 <= j["state"] <= j["state_max"] + 1e-9):
                rep.fail(pw, f"joint.state {j['state']} is outside [0, state_max={j['state_max']}]")
        return W > 0 and H > 0
    except (KeyError, TypeError, ValueError) as e:
        rep.fail(where, f"frame.json is malformed ({e.__class__.__name__}: {e})")
        return False


def check_frame(frame_dir: Path, rep: Report, assets_dir: Path | None) -> dict | None:
    where = str(frame_dir)
    rep = _FrameReport(rep, frame_dir.name)
    for name in FRAME_FILES:
        if not (frame_dir / name).exists():
            rep.fail(where, f"{name} is missing")
            return None
    try:
        meta = read_json_object(frame_dir / "frame.json")
    except JsonFileError as e:
        rep.fail(where, f"frame.json: {e.reason}")
        return None
    if not check_frame_json(meta, where, rep):
        return None
    W, H = meta["camera"]["width"], meta["camera"]["height"]
    arrays = {}
    for name, dtype, shape in (("rgb.png", np.uint8, (H, W, 3)), ("instance.png", np.uint8, (H, W)),
                               ("part.png", np.uint16, (H, W))):
        try:
            a = read_png(frame_dir / name)
        except Exception as e:
            rep.fail(where, f"{name} cannot be read ({e.__class__.__name__}: {e})")
            return None
        if a.dtype != dtype or a.shape != shape:
            rep.fail(where, f"{name} has dtype {a.dtype} shape {a.shape}, expected {np.dtype(dtype)} {shape}")
            return None
        arrays[name] = a
    try:
        depth = read_depth_exr(frame_dir / "depth.exr")
    except Exception as e:
        rep.fail(where, f"depth.exr cannot be read ({e.__class__.__name__}: {e})")
        return None
    if depth.dtype != np.float32 or depth.shape != (H, W):
        rep.fail(where, f"depth.exr has dtype {depth.dtype} shape {depth.shape}, expected float32 {(H, W)}")
        return None
    if not np.all(np.isfinite(depth)) or np.any(depth < 0):
        rep.fail(where, "depth.exr has negative or non-finite values")
    part, inst = arrays["part.png"], arrays["instance.png"]
    part_ids = {p["id"]: p for p in meta["parts"]}
    inst_ids = {i["id"] for i in meta["instances"]}
    extra = set(np.unique(part).tolist()) - set(part_ids) - {0}
    if extra:
        rep.fail(where, f"part.png holds ids {sorted(extra)} that frame.json does not list")
    extra = set(np.unique(inst).tolist()) - inst_ids - {0}
    if extra:
        rep.fail(where, f"instance.png holds ids {sorted(extra)} that frame.json does not list")
    lut = np.zeros(max(part_ids, default=0) + 1, dtype=np.int64)
    for pid, p in part_ids.items():
        lut[pid] = p["instance"]
    if not extra and np.any(lut[np.clip(part, 0, len(lut) - 1)] != inst):
        rep.fail(where, "instance.png disagrees with part.png and the parts' instances")
    counts = np.bincount(part.ravel(), minlength=len(lut))
    for pid, p in part_ids.items():
        if "pixels" in p and int(p["pixels"]) != int(counts[pid]):
            rep.fail(where, f"part {pid}: pixels {p['pixels']} but part.png has {counts[pid]}")
        if assets_dir is not None and not (assets_dir / p["asset"]).parent.parent.joinpath("asset.json").exists():
            rep.fail(where, f"part {pid}: asset {p['asset'].split('/')[0]!r} has no asset.json")
    if np.any((depth == 0) & (part > 0)):
        rep.fail(where, "part pixels without depth")
    return {"meta": meta, "depth": depth, "part": part}


def check_asset(d: Path, rep: Report) -> None:
    where = str(d)
    try:
        info = read_json_object(d / "asset.json")
    except (OSError, JsonFileError) as e:
        rep.fail(where, f"asset.json: {read_problem(e)}")
        return
    for k in ("id", "category", "source", "split", "parts"):
        if k not in info:
            rep.fail(where, f"asset.json: missing key '{k}'")
    parts = info.get("parts", [])
    if not isinstance(parts, list) or not all(isinstance(p, dict) and isinstance(p.get("index"), int) for p in parts):
        rep.fail(where, "asset.json: 'parts' is not a list of parts, each with an integer 'index'")
        return
    for p in parts:
        if "shape_error" in p:
            continue
        pd = d / "parts" / str(p["index"])
        if not (pd / "watertight.ply").exists() or not (pd / "occupancy.npz").exists():
            rep.fail(where, f"part {p['index']}: watertight.ply or occupancy.npz is missing")
            continue
        try:
            with np.load(pd / "occupancy.npz") as z:
                pts, occ = z["points"], z["occupancies"]
                kind = z["kind"] if "kind" in z else None
            if pts.dtype != np.float16 or pts.ndim != 2 or pts.shape[1] != 3:
                rep.fail(where, f"part {p['index']}: occupancy points are {pts.dtype} {pts.shape}, expected float16 Nx3")
            if occ.dtype != np.uint8 or len(occ) != (len(pts) + 7) // 8:
                rep.fail(where, f"part {p['index']}: occupancies are not packed bits of {len(pts)} points")
            if kind is not None and (len(kind) != len(pts) or not set(np.unique(kind)) <= {0, 1, 2}
                                     or np.abs(pts[kind == 0].astype(np.float32)).max(initial=0) > 0.5):
                rep.fail(where, f"part {p['index']}: occupancy 'kind' does not label N points 0/1/2 "
                                "with the uniform ones (0) inside [-0.5, 0.5]^3")
        except Exception as e:
            rep.fail(where, f"part {p['index']}: occupancy.npz unreadable ({e})")


class _FrameReport:
    """A Report whose problems name one frame."""

    def __init__(self, rep: Report, frame: str):
        self.rep, self.frame = rep, frame

    def fail(self, where, msg: str, **detail) -> None:
        self.rep.fail(where, msg, frame=self.frame, **detail)


def deep_check(scene_dir: Path, frames: list[dict], rep: Report, hfov_deg: float | None, roots: Roots) -> None:
    from ..assets.model import AssetError
    from ..io import camera_K, frame_state
    from ..scene.sample import scene_geometry
    from ..scene.spec import SceneFileError, SceneSpec
    from ..scene.states import scene_at_state

    from .maps import check_maps
    from .sensor import check_sensor_depth
    from .states import check_states

    try:
        spec = SceneSpec.read(scene_dir / SCENE_FILE, roots)
        views = [scene_at_state(spec, k) for k in range(1 + len(spec.states))]
        geoms = [scene_geometry(v) for v in views]
    except (RootError, AssetError, SceneFileError) as e:
        rep.fail(scene_dir, f"cannot ray-cast the scene for the deep checks: {e}")
        return
    for fr in frames:
        meta, depth, part = fr["meta"], fr["depth"], fr["part"]
        k = frame_state(meta)
        if k >= len(views):
            rep.fail(f"{scene_dir}/{meta['frame']}", f"frame.json's state {k} is not one of scene.json's")
            continue
        geom = geoms[k]
        where = f"{scene_dir}/{meta['frame']}"
        frep = _FrameReport(rep, meta["frame"])
        cam = meta["camera"]
        K = camera_K(meta)
        W, H = cam["width"], cam["height"]
        check_sensor_depth(scene_dir / meta["frame"], depth, spec.sensor, frep, where)
        if hfov_deg is not None:
            fx = W / 2 / np.tan(np.radians(hfov_deg) / 2)
            if abs(K[0, 0] - fx) > 1e-6 * fx or abs(K[1, 1] - fx) > 1e-6 * fx or K[0, 2] != (W - 1) / 2 \
                    or K[1, 2] != (H - 1) / 2:
                frep.fail(where, f"K {K.tolist()} does not match the configured field of view {hfov_deg} deg",
                          check="field_of_view")
        d_rc, _, p_rc = geom.cast(np.asarray(cam["world_from_camera"]), K, W, H)
        obj = (p_rc > 0) | (part > 0)
        if not obj.any():
            continue
        err = np.abs(d_rc - depth)[obj]
        med_mm = float(np.median(err) * 1000)
        agree = float((p_rc == part)[obj].mean())
        if med_mm >= 1.0:
            frep.fail(where, f"depth differs from the ray-cast scene by {med_mm:.3f} mm (median on object pixels)",
                      check="depth_median_mm", value=med_mm, limit=1.0)
        if agree < 0.99:
            frep.fail(where, f"part mask agrees with ray-cast part ids on {agree * 100:.2f}% of object pixels (< 99%)",
                      check="part_agreement", value=agree, limit=0.99)
        inside = _in_box(meta, depth, part, K, frep, where)
        normals = check_maps(scene_dir / meta["frame"], meta, depth, part, views[k], frep, where)
        rep.deep.append(FrameCheck(f"{meta['split']}/{meta['scene']}/{meta['frame']}", med_mm, agree,
                                   min(inside) if inside else None, normals))
    if spec.states:
        check_states(scene_dir, spec, {fr["meta"]["frame"]: fr for fr in frames}, lambda f: _FrameReport(rep, f))


def _in_box(meta: dict, depth, part, K, rep: "_FrameReport", where: str) -> list[float]:
    """Each non-ignored part's share of pixels that, lifted, lie inside its box."""
    pts = backproject(depth, K)
    ignored = {i["id"] for i in meta["instances"] if i["ignored"]}
    shares = []
    for p in meta["parts"]:
        m = part == p["id"]
        if p["instance"] in ignored or m.sum() < 20:
            continue
        b = p["box"]
        tol = 0.01 + 0.02 * float(np.max(b["size"]))
        inside = float(points_in_box(pts[m], b["center"], b["rotation"], b["size"], tol).mean())
        shares.append(inside)
        if inside < 0.98:
            rep.fail(where, f"part {p['id']}: only {inside * 100:.1f}% of its pixels lie inside its box (< 98%)",
                     check="in_box", value=inside, limit=0.98)
    return shares


def check_lists(root: Path, rep: Report) -> None:
    """train.txt and val.txt, where present: disjoint, every line a trainval frame on disk, and
    together every trainval frame."""
    from ..io import read_frame_list

    lists = {}
    for name, f in LISTS.items():
        if (root / f).exists():
            try:
                lists[name] = read_frame_list(root / f)
            except (FileError, OSError) as e:
                rep.fail(root / f, read_problem(e))
                return
    if not lists:
        return
    frames_on_disk = {f"trainval/{sc.name}/{fr.name}" for _, sc in iter_scenes(root, ("trainval",)) for fr in frames_of(sc)}
    listed = [k for v in lists.values() for k in v]
    if len(listed) != len(set(listed)):
        rep.fail(root, "train.txt and val.txt share frames or repeat one")
    if set(listed) != frames_on_disk:
        extra, miss = sorted(set(listed) - frames_on_disk)[:3], sorted(frames_on_disk - set(listed))[:3]
        rep.fail(root, f"train.txt + val.txt differ from the trainval frames on disk (listed, not on disk: {extra}; "
                       f"on disk, not listed: {miss})")


@dataclass
class Expected:
    """What every scene of a dataset must carry: the recorded seed and render settings
    (``strict`` False for datasets written before dataset.json had a config hash: warnings)."""

    seed: int
    render: dict
    strict: bool = True

    @classmethod
    def of(cls, ds: dict, rep: Report, where) -> "Expected | None":
        from ..config import ConfigError, as_recorded, load_config

        try:
            cfg = load_config(data=as_recorded(ds["config"]))
        except ConfigError as e:
            rep.warnings.append(f"{where}: its config does not load here ({e}); scenes not checked against it")
            return None
        strict = "config_hash" in ds
        if not strict:
            rep.warnings.append(f"{where}: written before datasets recorded their config hash; scenes whose seed "
                                "or render settings differ from its config are reported as warnings")
        return cls(cfg.seed, cfg.render.output_json(), strict)


def check_scene_identity(sc: Path, spec: dict, exp: Expected, rep: Report) -> None:
    """The scene was made with the dataset's seed and render settings (not a resumed run's others)."""
    from ..config import RenderConfig
    from ..scene.spec import RENDER_BEFORE_KEYS
    from ..seeding import frame_seed

    note = rep.fail if exp.strict else (lambda where, msg: rep.warnings.append(f"{where}: {msg}"))
    if spec.get("seed") != exp.seed:
        note(sc, f"scene seed {spec.get('seed')} differs from the dataset's seed {exp.seed}")
    else:
        for c in spec.get("cameras", []):
            want = frame_seed(exp.seed, spec["split"], spec["index"], int(c["id"]))
            if c.get("seed") != want:
                note(sc, f"camera {c['id']}: seed {c.get('seed')} is not derived from the dataset's seed ({want})")
                break
    render = RenderConfig.model_validate({**RENDER_BEFORE_KEYS, **spec.get("render", {})}).output_json()
    differ = [k for k in exp.render if render.get(k) != exp.render[k]]
    if differ:
        k = differ[0]
        note(sc, f"render.{k} is {json.dumps(render.get(k))}, the dataset's config says {json.dumps(exp.render[k])}"
                 + (f" (and {len(differ) - 1} more keys)" if len(differ) > 1 else ""))


def check_scene_assets(sc: Path, spec: dict, assets_dir: Path, rep: Report) -> None:
    """Each instance's asset is the exported one of its model: asset.json's model, category and
    flip are the instance's, and its split (the manifest's, where the model was assigned) is the
    scene's, so no test model appears in a trainval scene."""
    for ins in spec.get("instances", []):
        where = f"{sc}: instance {ins.get('id')}"
        try:
            info = read_json_object(assets_dir / str(ins.get("asset")) / "asset.json")
        except (OSError, JsonFileError):
            continue  # a missing asset.json is the frames' failure (check_frame), an unreadable one check_asset's
        for key, want in (("model", ins.get("model")), ("category", ins.get("category")), ("flip", ins.get("flip")),
                          ("split", spec.get("split"))):
            if key in info and info[key] != want:
                rep.fail(where, f"asset {ins.get('asset')!r}: asset.json's {key} is {json.dumps(info.get(key))}, "
                                f"the scene's {json.dumps(want)}")


def check_scene(sc: Path, rep: Report, assets_dir: Path | None, deep: bool, hfov_deg: float | None,
                roots: Roots | None = None, expected: Expected | None = None) -> None:
    """One scene folder's frames (and, with ``deep``, its labels against the ray cast).

    ``assets_dir`` None leaves out the check that every part's asset exists, for a scene
    checked before the run has exported its assets (``generate --check``).
    """
    rep.scenes += 1
    if not (sc / SCENE_FILE).exists():
        rep.fail(sc, "scene.json is missing")
        return
    try:
        spec = read_json_object(sc / SCENE_FILE)
    except JsonFileError as e:
        rep.fail(sc, f"scene.json: {e.reason}")
        return
    if expected is not None:
        check_scene_identity(sc, spec, expected, rep)
    if assets_dir is not None:
        check_scene_assets(sc, spec, assets_dir, rep)
    listed = set(scene_frame_names(spec))
    present = {f.name for f in sc.iterdir() if f.is_dir()}
    if listed != present:
        rep.fail(sc, f"frames on disk {sorted(present)} differ from scene.json's cameras and states {sorted(listed)}")
    good = []
    for fid in sorted(present):
        rep.frames += 1
        r = check_frame(sc / fid, rep, assets_dir)
        if r is not None:
            good.append(r)
    if deep and good:
        deep_check(sc, good, rep, hfov_deg, roots or Roots.from_env(sc.parent.parent))


def check_dataset_file(ds_file: Path, rep: Report) -> tuple[float | None, "Expected | None"]:
    """dataset.json's keys; the camera's field of view and what every scene must carry."""
    try:
        ds = read_json_object(ds_file)
    except JsonFileError as e:
        rep.fail(ds_file, e.reason)
        return None, None
    for k in ("format", "config", "seed", "generator", "splits"):
        if k not in ds:
            rep.fail(ds_file, f"missing key '{k}'")
    if ds.get("complete") is False:
        rep.warnings.append(f"{ds_file}: the run that wrote it did not finish (complete: false); "
                            "resume it to complete the dataset")
    if "config" not in ds:
        return None, None
    camera = ds["config"].get("camera") if isinstance(ds["config"], dict) else None
    hfov = camera.get("hfov_deg") if isinstance(camera, dict) else None
    return hfov, Expected.of(ds, rep, ds_file)


def validate(root: str | Path, deep: bool = False, progress: bool = False, roots: Roots | None = None) -> Report:
    """Check a dataset folder; the deep checks find the meshes through ``roots`` (default: the
    environment's, roots.py)."""
    root = Path(root)
    roots = (roots or Roots.from_env()).with_dataset(root)
    rep = Report()
    ds_file = root / DATASET_FILE
    hfov = expected = None
    if not ds_file.exists():
        rep.fail(root, "dataset.json is missing")
    else:
        hfov, expected = check_dataset_file(ds_file, rep)
    assets_dir = root / "assets"
    scenes = [sc for _, sc in iter_scenes(root)]
    it = scenes
    if progress:
        from tqdm import tqdm

        it = tqdm(scenes, desc="validate", unit="scene")
    for sc in it:
        check_scene(sc, rep, assets_dir, deep, hfov, roots, expected)
    check_lists(root, rep)
    if assets_dir.is_dir():
        for d in sorted(assets_dir.iterdir()):
            if d.is_dir():
                rep.assets += 1
                check_asset(d, rep)
    if rep.frames == 0:
        rep.fail(root, "no frames found")
    return rep
