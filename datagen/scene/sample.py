"""Sample a whole scene: instances, placement, room, cameras with visibility, appearance.

In: config, asset manifest, split and scene index. Out: a SceneSpec whose cameras all
see at least one non-ignored instance. All randomness comes from streams keyed by
(seed, split, scene index, attempt, purpose); a scene that cannot be placed or gets
no usable camera is re-sampled with the next attempt number.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..articulation.instance import InstanceSpec, sample_instance
from ..assets.library import load_entry
from ..assets.lighting import HdrMap
from ..assets.manifest import Manifest
from ..assets.model import AssetError
from ..assets.textures import MaterialPool
from ..camera.sampling import camera_intrinsics, sample_camera
from ..colour import cct_rgb
from ..config import Config
from ..layout import frame_id
from ..seeding import frame_seed, scene_rng
from ..visibility.raycast import Labelled, SceneGeometry, is_ignored
from .placement import PlacementFailed, place_instances, room_bounds, scene_center
from .posed import instance_boxes, part_mesh_world, room_mesh
from .states import part_motions, reach, sample_states, scene_at_state
from .spec import AreaLight, CameraSpec, LightingSpec, PartMaterials, RoomSpec, SamplingLog, SceneSpec


class SceneFailed(RuntimeError):
    pass


def scene_geometry(spec: SceneSpec, with_room: bool = True) -> SceneGeometry:
    ids = spec.part_ids()
    pieces = [Labelled(part_mesh_world(i, p), i.id, ids[(i.id, p.index)]) for i in spec.instances for p in i.parts]
    if with_room:
        pieces.append(Labelled(room_mesh(spec.room), 0, 0))
    return SceneGeometry(pieces, {i.id: instance_boxes(i) for i in spec.instances})


def available_categories(cfg: Config, man: Manifest, split: str) -> list[str]:
    """Categories with at least one model in the split, in the config's order."""
    pools = man.by_split(split, cfg.assets.categories)
    return [c for c in cfg.assets.categories if pools.get(c)]


def _choose_instances(cfg: Config, man: Manifest, split: str, index: int, rs: np.random.Generator,
                      log: SamplingLog) -> list[InstanceSpec]:
    bad_models = log.skipped_models
    pools = man.by_split(split, cfg.assets.categories)
    cats = available_categories(cfg, man, split)
    if not cats:
        raise SceneFailed(f"no models for split {split!r} in categories {cfg.assets.categories}")
    n = int(rs.integers(cfg.scene.instances[0], cfg.scene.instances[1] + 1))
    out = []
    # covering runs cycle the first instance over scenes numbered across splits; marginals stay uniform
    offset = cfg.splits["trainval"].scenes if split == "test" and "trainval" in cfg.splits else 0
    for k in range(n):
        cat = cats[int(rs.integers(len(cats)))]
        if k == 0 and cfg.scene.cover == "categories":
            cat = cats[(index + offset) % len(cats)]
        candidates = [e for e in pools[cat] if e.id not in bad_models]
        if k == 0 and cfg.scene.cover == "models":
            models = sorted((e for c in cats for e in pools[c] if e.id not in bad_models), key=lambda e: e.id)
            candidates = [models[index % len(models)]] if models else []
            cat = candidates[0].category if candidates else cat
        model = None
        while candidates and model is None:
            entry = candidates[int(rs.integers(len(candidates)))]
            try:
                model = load_entry(man, entry.id, cfg)
            except AssetError as e:  # skip the model, report it, draw another
                bad_models[entry.id] = str(e)
                candidates = [c for c in candidates if c.id != entry.id]
        if model is None:
            raise SceneFailed(f"no usable {cat} model in split {split!r}: {sorted(bad_models)}")
        inst = sample_instance(model, rs, cfg.augment, log)
        inst.id = k + 1
        out.append(inst)
    return out


def _appearance(cfg: Config, spec: SceneSpec, rm: np.random.Generator, rl: np.random.Generator,
                hdr_pool: list[HdrMap]):
    pool = MaterialPool(spec.split, cfg.materials.library, cfg.materials.part_pool,
                        cfg.materials.room_pool.get(spec.split, 64))
    spec.room.floor_material = pool.floor(rm)
    spec.room.wall_material = pool.wall(rm)
    if spec.split in cfg.materials.randomize_splits:
        for inst in spec.instances:
            k = int(rm.integers(cfg.materials.per_instance[0], cfg.materials.per_instance[1] + 1))
            choices = [pool.part(rm) for _ in range(k)]
            glass = pool.glass(rm)
            for p in inst.parts:
                spec.part_materials[f"{inst.id}/{p.index}"] = PartMaterials(choices[int(rm.integers(k))], glass)
    hdr = hdr_pool[int(rl.integers(len(hdr_pool)))]
    spec.lighting = LightingSpec(hdr, float(rl.uniform(0, 2 * np.pi)), float(rl.uniform(*cfg.lighting.strength)))
    if rl.random() < cfg.lighting.interior_light_probability:
        c = spec.room
        spec.lighting.area_light = AreaLight(
            position=[float(rl.uniform(*c.x)), float(c.height - 0.05), float(rl.uniform(*c.z))],
            size=float(rl.uniform(0.5, 1.5)),
            power=float(rl.uniform(15, 80)),  # watts: a ceiling lamp, comparable to the sky through the open top
            color=cct_rgb(rl.uniform(2700, 6500)).clip(0, 10).tolist())


def camera_visibility(cfg: Config, geom: SceneGeometry, T: np.ndarray, K: np.ndarray, region: str) -> dict:
    """What a camera at ``T`` sees of each instance, with the paper's ignore rule applied."""
    v = cfg.visibility
    vis = geom.visibility(T, K, cfg.camera.width, cfg.camera.height, v.scale, v.border)
    for d in vis.values():
        d.ignored = bool(is_ignored(d, v.max_occlusion, v.max_truncation, v.min_pixels))
        d.region = region
    return vis


def fill_states(cfg: Config, spec: SceneSpec) -> None:
    """Each later state's visibility by camera (the cameras are state 0's, so an instance may be
    ignored at one state and not at another) and each part's motion from the state before."""
    for k, st in enumerate(spec.states, start=1):
        geom = scene_geometry(scene_at_state(spec, k))
        for cam in spec.cameras:
            region = next((d.region for d in cam.visibility.values()), "")
            st.visibility[cam.id] = camera_visibility(cfg, geom, np.asarray(cam.world_from_camera), np.asarray(cam.K),
                                                      region)
        st.from_previous = {pid: np.round(T, 12).tolist() for pid, T in part_motions(spec, k - 1).items()}


def sample_cameras(cfg: Config, spec: SceneSpec, geom: SceneGeometry, footprints, rc: np.random.Generator):
    K = camera_intrinsics(cfg.camera)
    center = scene_center(footprints)
    boxes = [instance_boxes(i) for i in spec.instances]
    room = (spec.room.x, spec.room.z)
    cams, rejected = [], {}
    wanted = cfg.cameras_per_scene(spec.split)
    for _ in range(wanted * cfg.camera.tries):
        if len(cams) == wanted:
            break
        T, why = sample_camera(rc, cfg.camera, center, footprints, boxes, room)
        if T is None:
            rejected[why] = rejected.get(why, 0) + 1
            continue
        vis = camera_visibility(cfg, geom, T, K, why)
        if all(d.ignored for d in vis.values()):
            rejected["no_visible_instance"] = rejected.get("no_visible_instance", 0) + 1
            continue
        fid = len(cams)
        cams.append(CameraSpec(frame_id(fid), T.tolist(), K.tolist(), cfg.camera.width, cfg.camera.height,
                               frame_seed(cfg.seed, spec.split, spec.index, fid), vis))
    return cams, rejected


@dataclass
class SamplingSeconds:
    """Seconds a scene's sampling spent in instances + placement and in cameras + visibility."""

    placement: float = 0.0
    cameras: float = 0.0


def sample_scene(cfg: Config, man: Manifest, split: str, index: int, hdr_pool: list[HdrMap],
                 seconds: SamplingSeconds | None = None) -> SceneSpec:
    """``seconds`` (optional) receives the time spent, by stage."""
    import time

    log = SamplingLog()
    seconds = seconds if seconds is not None else SamplingSeconds()
    for attempt in range(cfg.scene.max_attempts):
        log.attempts = attempt + 1
        t0 = time.perf_counter()
        rs = scene_rng(cfg.seed, split, index, attempt, "scene")
        instances = _choose_instances(cfg, man, split, index, rs, log)
        later = sample_states(instances, cfg.states, scene_rng(cfg.seed, split, index, attempt, "states"), cfg.augment)
        try:
            footprints, rej = place_instances(instances, rs, cfg.scene, reach(instances, later))
        except PlacementFailed as e:
            log.failures.append(f"attempt {attempt}: {e}")
            seconds.placement += time.perf_counter() - t0
            continue
        log.placement_rejections += rej
        center = scene_center(footprints)
        x, z = room_bounds(footprints, center, cfg.camera.distance[1], rs, cfg.scene.room.margin)
        room = RoomSpec(x, z, float(rs.uniform(*cfg.scene.room.wall_height)))
        spec = SceneSpec(split, index, cfg.seed, attempt, room, instances, states=later)
        geom = scene_geometry(spec)
        t1 = time.perf_counter()
        seconds.placement += t1 - t0
        cams, rejected = sample_cameras(cfg, spec, geom, footprints, scene_rng(cfg.seed, split, index, attempt, "camera"))
        seconds.cameras += time.perf_counter() - t1
        for k, v in rejected.items():
            log.camera_rejections[k] = log.camera_rejections.get(k, 0) + v
        log.cameras_sampled += len(cams) + sum(rejected.values())
        if not cams:
            log.failures.append(f"attempt {attempt}: no camera sees a non-ignored instance")
            continue
        spec.cameras = cams
        fill_states(cfg, spec)
        _appearance(cfg, spec, scene_rng(cfg.seed, split, index, attempt, "materials"),
                    scene_rng(cfg.seed, split, index, attempt, "lighting"), hdr_pool)
        spec.render = cfg.render.model_copy()
        spec.sensor = cfg.sensor.model_copy() if cfg.sensor.on else None
        spec.log = log
        return spec
    raise SceneFailed(f"{split} scene {index}: no valid scene after {cfg.scene.max_attempts} attempts ({log.failures[-3:]})")
