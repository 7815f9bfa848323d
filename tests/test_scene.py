"""Scenes, cameras and visibility: every constraint of SPEC.md sections 4-6, on many random scenes."""
import json

import numpy as np
import pytest
import trimesh
from shapely.geometry import Point

from datagen.assets.lighting import hdr_pool
from datagen.camera.sampling import distance_to_box
from datagen.config import load_config
from datagen.scene.placement import footprint, world_footprint
from datagen.scene.sample import instance_boxes, part_mesh_world, sample_scene, scene_geometry, scene_center
from datagen.visibility.raycast import is_ignored

from conftest import REPO

N_SCENES = 200


@pytest.fixture(scope="module")
def scenes(test_config, manifest, cache_dir):
    pools = {s: hdr_pool(s, None, 2, cache_dir, (16, 32)) for s in ("trainval", "test")}
    out = []
    for i in range(N_SCENES):
        split = "test" if i % 5 == 0 else "trainval"
        out.append(sample_scene(test_config, manifest, split, i, pools[split]))
    return out


def test_instances_categories_and_models_come_from_the_split(scenes, manifest):
    split_of = {m.id: m.split for m in manifest.models}
    counts = set()
    for s in scenes:
        counts.add(len(s.instances))
        assert 1 <= len(s.instances) <= 4
        for inst in s.instances:
            assert split_of[inst.model_id] == s.split
    assert counts == {1, 2, 3, 4}


def test_yaw_floor_and_gaps(scenes, test_config):
    lo, hi = test_config.scene.gap
    yaws = []
    for s in scenes:
        fps = [world_footprint(footprint(i), i.yaw, i.position) for i in s.instances]
        for k, inst in enumerate(s.instances):
            yaws.append(inst.yaw)
            assert abs(inst.yaw) <= np.radians(90) + 1e-9
            assert inst.position[1] == 0.0
            pts = np.concatenate([part_mesh_world(inst, p).vertices for p in inst.parts])
            assert pts[:, 1].min() >= -1e-6  # standing on the floor, nothing below it
            if len(fps) > 1:
                d = [fps[k].distance(f) for j, f in enumerate(fps) if j != k]
                assert min(d) >= lo - 1e-6  # no interpenetration, even with parts swept open
                assert min(d) <= hi + 1e-6  # nearest neighbour within 0.8 m
    assert min(yaws) < -1.0 and max(yaws) > 1.0


def test_swept_parts_do_not_interpenetrate(scenes):
    """3D check: no vertex of one instance's swept parts lies inside another instance's hull."""
    assert sum(len(s.instances) > 1 for s in scenes[:60]) >= 5  # scenes with neighbours to check
    for s in scenes[:60]:
        hulls = []
        for inst in s.instances:
            W = inst.world_from_object()
            pts = np.concatenate([p.sweep_points() for p in inst.parts])
            hulls.append(trimesh.convex.convex_hull(pts @ W[:3, :3].T + W[:3, 3]))
        for a in range(len(hulls)):
            for b in range(len(hulls)):
                if a != b:
                    assert not hulls[b].contains(hulls[a].vertices).any()


def test_room_holds_instances_and_cameras(scenes):
    assert scenes and all(s.instances and s.cameras for s in scenes)
    for s in scenes:
        (x0, x1), (z0, z1) = s.room.x, s.room.z
        for inst in s.instances:
            f = world_footprint(footprint(inst), inst.yaw, inst.position)
            bx0, bz0, bx1, bz1 = f.bounds
            assert x0 <= bx0 and bx1 <= x1 and z0 <= bz0 and bz1 <= z1
        for c in s.cameras:
            e = np.asarray(c.world_from_camera)[:3, 3]
            assert x0 < e[0] < x1 and z0 < e[2] < z1 and 0 < e[1] < s.room.height


def test_camera_constraints(scenes, test_config):
    cc = test_config.camera
    regions = {"hull": 0, "sector": 0}
    for s in scenes:
        assert 1 <= len(s.cameras) <= cc.per_scene
        fps = [world_footprint(footprint(i), i.yaw, i.position) for i in s.instances]
        center = scene_center(fps)
        boxes = [instance_boxes(i) for i in s.instances]
        for c in s.cameras:
            T = np.asarray(c.world_from_camera)
            eye, R = T[:3, 3], T[:3, :3]
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
            assert R[1, 2] < 0  # optical axis looks down: the upper hemisphere
            assert R[1, 1] < 0  # image y points down in the world: frames are upright
            for parts in boxes:
                assert min(distance_to_box(eye, *b) for b in parts) >= cc.min_distance - 1e-9
            in_hull = any(f.contains(Point(eye[0], eye[2])) for f in fps)
            rel = eye[[0, 2]] - center[[0, 2]]
            r, ang = np.linalg.norm(rel), np.degrees(np.arctan2(rel[0], rel[1]))
            in_sector = cc.distance[0] - 1e-9 <= r <= cc.distance[1] + 1e-9 and abs(ang) <= cc.sector_deg + 1e-9
            assert in_hull or in_sector
            regions["sector" if in_sector else "hull"] += 1
            assert cc.height_range[0] <= eye[1] <= cc.height_range[1]
    assert regions["sector"] > 0 and regions["hull"] > 0


def test_every_frame_has_a_non_ignored_instance(scenes, test_config):
    v = test_config.visibility
    assert sum(len(s.cameras) for s in scenes) >= len(scenes)
    for s in scenes:
        for c in s.cameras:
            assert any(not d.ignored for d in c.visibility.values())
            for d in c.visibility.values():
                assert d.ignored == is_ignored(d, v.max_occlusion, v.max_truncation, v.min_pixels)
                assert 0 <= d.visible_fraction <= 1 and 0 <= d.truncated_fraction <= 1


def test_same_seed_same_scene_json(test_config, manifest, cache_dir):
    pool = hdr_pool("trainval", None, 2, cache_dir, (16, 32))
    a = sample_scene(test_config, manifest, "trainval", 17, pool).to_json()
    b = sample_scene(test_config, manifest, "trainval", 17, pool).to_json()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    c = sample_scene(test_config, manifest, "trainval", 18, pool).to_json()
    assert json.dumps(a, sort_keys=True) != json.dumps(c, sort_keys=True)


def test_scene_json_round_trips_and_older_files_keep_the_render_they_had(test_config, manifest, cache_dir):
    from datagen.scene.spec import SceneSpec

    pool = hdr_pool("trainval", None, 2, cache_dir, (16, 32))
    d = sample_scene(test_config, manifest, "trainval", 17, pool).to_json()
    assert SceneSpec.from_json(d).to_json() == d
    for key in ("world_map_resolution", "sampling_pattern"):  # written before these keys existed
        del d["render"][key]
    r = SceneSpec.from_json(d).render
    assert (r.world_map_resolution, r.sampling_pattern) == (0, "tabulated_sobol")


BROKEN_SCENES = {
    "not UTF-8": (lambda d: "{\"split\": \"caf\u00e9\"}".encode("latin-1"), "not UTF-8 text"),
    "truncated": (lambda d: json.dumps(d)[:200].encode(), "not valid JSON (line 1 column"),
    "no parts": (lambda d: _without(d, lambda x: x["instances"][0].pop("parts")), "field 'parts' is missing"),
    "bad render": (lambda d: _without(d, lambda x: x["render"].update(samples="many")), "field 'render.samples'"),
    "bad format": (lambda d: _without(d, lambda x: x.update(format="other/9")), "field 'format' is 'other/9'"),
}


def _without(d, edit):
    d = json.loads(json.dumps(d))
    edit(d)
    return json.dumps(d).encode()


@pytest.mark.parametrize("case", BROKEN_SCENES)
def test_a_broken_scene_json_is_one_line_naming_the_file_and_field(case, test_config, manifest, cache_dir, tmp_path):
    from datagen.roots import Roots
    from datagen.scene.spec import SceneFileError, SceneSpec

    pool = hdr_pool("test", None, 2, cache_dir, (16, 32))
    spec = sample_scene(test_config, manifest, "test", 3, pool)
    roots = Roots.from_env()
    good = tmp_path / "good.json"
    spec.write(good, roots)
    assert SceneSpec.read(good, roots).to_json() == spec.to_json()
    write, expected = BROKEN_SCENES[case]
    bad = tmp_path / "scene.json"
    bad.write_bytes(write(json.loads(good.read_text())))
    with pytest.raises(SceneFileError) as err:
        SceneSpec.read(bad, roots)
    assert str(err.value).startswith(f"{bad}: ") and expected in str(err.value) and "\n" not in str(err.value)


def _brute_force(geom, spec, cam, border=1.0):
    """Full-resolution count, written independently: one ray per pixel of the enlarged image."""
    T = np.asarray(cam.world_from_camera)
    K = np.asarray(cam.K)
    W, H = cam.width, cam.height
    us = np.arange(-border * W, (1 + border) * W)  # OpenCV: integer coordinates are pixel centres
    vs = np.arange(-border * H, (1 + border) * H)
    U, V = np.meshgrid(us, vs)
    inside = ((U >= 0) & (U <= W - 1) & (V >= 0) & (V <= H - 1)).ravel()
    d = np.stack([(U - K[0, 2]) / K[0, 0], (V - K[1, 2]) / K[1, 1], np.ones_like(U)], -1).reshape(-1, 3) @ T[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(T[:3, 3], d.shape).copy()
    meshes = {i.id: trimesh.util.concatenate([part_mesh_world(i, p) for p in i.parts]) for i in spec.instances}
    scene = trimesh.util.concatenate(list(meshes.values()))
    owner = np.concatenate([np.full(len(meshes[i.id].faces), i.id) for i in spec.instances])
    first = scene.ray.intersects_first(o[inside], d[inside])
    hit = np.where(first >= 0, owner[np.maximum(first, 0)], 0)
    out = {}
    for iid, m in meshes.items():
        alone = m.ray.intersects_any(o, d)
        sil_in, sil_all = (alone & inside).sum(), alone.sum()
        out[iid] = ((hit == iid).sum() / sil_in if sil_in else 0.0, 1 - sil_in / sil_all if sil_all else 1.0, sil_in)
    return out


def test_reduced_ray_cast_agrees_with_brute_force_within_2_percent(manifest, cache_dir):
    """The default: paper resolution, rays on every second pixel, image enlarged by its size per side."""
    cfg = load_config(REPO / "configs" / "test.yaml", [f"cache_dir={cache_dir}", "camera.width=640",
                                                       "camera.height=360", "visibility.scale=0.5",
                                                       "visibility.border=1.0"])
    pool = hdr_pool("trainval", None, 2, cache_dir, (16, 32))
    checked = 0
    worst = 0.0
    for i in range(10):
        s = sample_scene(cfg, manifest, "trainval", 1000 + i, pool)
        geom = scene_geometry(s, with_room=False)
        for cam in s.cameras:
            fast = geom.visibility(np.asarray(cam.world_from_camera), np.asarray(cam.K), cam.width, cam.height, 0.5, 1.0)
            brute = _brute_force(geom, s, cam)
            for iid, (vis, trunc, sil) in brute.items():
                if sil < 4000:  # under 1000 rays (2% of the image) sampling error can pass 2%: see the bench
                    continue
                worst = max(worst, abs(fast[iid].visible_fraction - vis), abs(fast[iid].truncated_fraction - trunc))
                checked += 1
    assert checked >= 15
    assert worst <= 0.02, worst


def test_a_splits_own_camera_count_keeps_the_first_cameras_and_leaves_the_other_split(test_config, manifest, cache_dir):
    """``splits.test.cameras``: more scenes of fewer cameras for the same test frames; unset, the
    recorded config is the one recorded before the key."""
    pools = {s: hdr_pool(s, None, 2, cache_dir, (16, 32)) for s in ("trainval", "test")}
    one = test_config.model_copy(deep=True)
    one.splits["test"].cameras = 1
    assert "cameras" not in json.dumps(test_config.to_json()) and one.to_json()["splits"]["test"]["cameras"] == 1
    for split, i in (("test", 0), ("trainval", 1)):
        base, mine = sample_scene(test_config, manifest, split, i, pools[split]), sample_scene(one, manifest, split, i, pools[split])
        assert len(base.cameras) == test_config.camera.per_scene
        kept = 1 if split == "test" else test_config.camera.per_scene
        assert [c.world_from_camera for c in mine.cameras] == [c.world_from_camera for c in base.cameras[:kept]]
