"""The Blender stage: real Cycles renders at tiny size, checked against geometry computed another way."""
import shutil

import numpy as np
import pytest
from PIL import Image

from datagen.articulation.instance import make_instance
from datagen.assets.lighting import hdr_pool
from datagen.assets.loader import load_model
from datagen.camera.sampling import camera_intrinsics
from datagen.config import CameraConfig
from datagen.export.images import linear_to_srgb8
from datagen.geometry import look_at
from datagen.scene.sample import scene_geometry
from datagen.assets.textures import MaterialSpec
from datagen.config import RenderConfig
from datagen.scene.spec import CameraSpec, LightingSpec, RoomSpec, SceneSpec
from datagen.visibility.raycast import Visibility

from conftest import FIXTURES, needs_fixtures

pytestmark = [pytest.mark.heavy, needs_fixtures]


def one_model_scene(model, cache_dir, split="test", state=0.6, width=160, height=90, samples=4):
    inst = make_instance(model, False, np.full(3, 0.8), states={1: state})
    inst.id = 1
    room = RoomSpec([-3.0, 3.0], [-1.5, 4.0], 2.8, MaterialSpec(family="concrete", color=[0.5, 0.5, 0.5]),
                    MaterialSpec(family="paint", color=[0.8, 0.8, 0.75]))
    pool = hdr_pool(split, None, 1, cache_dir, (32, 64))
    cc = CameraConfig(width=width, height=height)
    top = max(p.box_center[1] + p.box_size[1] / 2 for p in inst.parts)
    T = look_at([0.4, top + 0.6, 2.2], [0.0, top * 0.5, 0.0])
    cam = CameraSpec("00", T.tolist(), camera_intrinsics(cc).tolist(), width, height, seed=7,
                     visibility={1: Visibility(1.0, 0.0)})
    spec = SceneSpec(split, 0, 0, 0, room, [inst], [cam], lighting=LightingSpec(pool[0], 0.3, 1.0),
                     render=RenderConfig(samples=samples, denoise=False, adaptive_threshold=0.0, max_bounces=2))
    return spec


@pytest.fixture(scope="module")
def session():
    from datagen.render.blender import BlenderSession

    s = BlenderSession("auto")
    yield s
    s.close()


def test_index_and_depth_passes_are_exact(session, cache_dir):
    model = load_model(FIXTURES / "7119")
    spec = one_model_scene(model, cache_dir, samples=8)
    session.build(spec)
    fr = session.render(spec.cameras[0])
    ids = set(spec.part_ids().values())
    assert set(np.unique(fr.part).tolist()) <= ids | {0}
    assert len(set(np.unique(fr.part).tolist()) & ids) == len(ids)  # both parts visible
    geom = scene_geometry(spec)
    cam = spec.cameras[0]
    d, _, p = geom.cast(np.asarray(cam.world_from_camera), np.asarray(cam.K), cam.width, cam.height)
    obj = (p > 0) | (fr.part > 0)
    assert np.median(np.abs(d - fr.depth)[obj]) < 1e-3
    assert (p == fr.part)[obj].mean() >= 0.99
    # z-depth, not ray length: room pixels far off-axis still agree with the planar ray cast
    room = (p == 0) & (d > 0)
    assert np.median(np.abs(d - fr.depth)[room]) < 1e-3


def test_textured_fixture_shows_its_texture(session, cache_dir, tmp_path):
    """Replacing the model's texture images with flat grey must change the rendered part."""
    src = FIXTURES / "11700"
    flat = tmp_path / "11700"
    shutil.copytree(src, flat)
    for img in (flat / "images").glob("*.jpg"):
        Image.new("RGB", Image.open(img).size, (128, 128, 128)).save(img)
    renders = []
    for d in (src, flat):
        spec = one_model_scene(load_model(d), cache_dir, state=0.3, samples=8)
        session.build(spec)
        fr = session.render(spec.cameras[0])
        renders.append((linear_to_srgb8(fr.rgb).astype(float), fr.part))
    (a, pa), (b, pb) = renders
    mask = (pa > 0) & (pb > 0)
    assert mask.sum() > 500
    assert np.abs(a - b)[mask].mean() > 8.0


def test_rgb_png_matches_blenders_standard_view_transform(session, cache_dir, tmp_path):
    import bpy

    spec = one_model_scene(load_model(FIXTURES / "11700"), cache_dir)
    session.build(spec)
    fr = session.render(spec.cameras[0])
    scene = bpy.context.scene
    scene.render.dither_intensity = 0.0
    s = scene.render.image_settings
    s.media_type, s.file_format, s.color_depth, s.color_mode = "IMAGE", "PNG", "8", "RGB"
    bpy.ops.render.render(write_still=False)
    path = tmp_path / "blender.png"
    bpy.data.images["Render Result"].save_render(filepath=str(path), scene=scene)
    theirs = np.asarray(Image.open(path).convert("RGB")).astype(int)
    ours = linear_to_srgb8(fr.rgb).astype(int)
    assert np.abs(theirs - ours).mean() < 1.0


def test_same_seed_same_pixels_other_seed_other_noise(session, cache_dir):
    spec = one_model_scene(load_model(FIXTURES / "11178"), cache_dir, samples=2)
    session.build(spec)
    a = session.render(spec.cameras[0]).rgb
    b = session.render(spec.cameras[0]).rgb
    spec.cameras[0].seed = 8
    c = session.render(spec.cameras[0]).rgb
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_device_choice_is_logged(cache_dir, caplog, tiny_dataset):
    """The device is logged once per worker (at its first scene) and recorded in scene.json."""
    import json
    import logging

    from datagen.render.blender import BlenderSession

    s = BlenderSession("cpu")
    spec = one_model_scene(load_model(FIXTURES / "11178"), cache_dir)
    with caplog.at_level(logging.INFO, logger="datagen.render"):
        s.build(spec)
        s.build(spec)
    s.close()
    said = [r.getMessage() for r in caplog.records if r.name == "datagen.render"]
    assert said == ["Cycles renders on CPU"] and s.device == "CPU"
    logged = {json.loads(f.read_text())["log"]["device"] for f in tiny_dataset.glob("*/*/scene.json")}
    assert logged == {"CPU"}  # no GPU on the test machine; select_device would name it


def test_blender_object_transforms_cannot_hold_shear(session):
    """Why meshes are placed in two steps: a sheared matrix_world does not survive in Blender."""
    import bpy
    import mathutils

    from datagen.geometry import rigid, rot_y

    ob = bpy.data.objects.new("probe", None)
    bpy.context.scene.collection.objects.link(ob)
    M = rigid(np.diag([1.5, 1.0, 0.5]) @ rot_y(0.8), [0.2, 0.1, -0.3])
    ob.matrix_world = mathutils.Matrix(M.tolist())
    bpy.context.view_layer.update()
    assert np.abs(np.array(ob.matrix_world) - M).max() > 0.1


def _sheared_instance(tmp_path, scale=(0.6, 1.3, 1.6)):
    from derived import modelled_open

    model = load_model(modelled_open(FIXTURES / "11178", tmp_path / "11178", "link_0", 0.7))
    inst = make_instance(model, True, np.asarray(scale), states={1: 0.5})
    return model, inst


def test_sheared_placement_is_exact(session, cache_dir, tmp_path):
    """A mesh modelled open, closed by a non-right angle and stretched: Blender puts every
    vertex where the spec does (matrix_world and evaluated vertices)."""
    import bpy
    from scipy.spatial import cKDTree

    from datagen.assets.model import load_mesh
    from datagen.geometry import transform_points
    from datagen.render.blender import BLENDER_FROM_WORLD
    from datagen.scene.posed import placed_meshes

    model, inst = _sheared_instance(tmp_path)
    door = [pm for pm in placed_meshes(inst) if pm.part == 1]
    G = door[0].world_from_mesh[:3, :3]
    AtA = G.T @ G
    assert np.abs(AtA - np.diag(np.diag(AtA))).max() > 0.05 * np.diag(AtA).max()  # the door's placement shears
    spec = one_model_scene(model, cache_dir)
    inst.id = 1
    spec.instances = [inst]
    session.build(spec)
    assert len(session.placed) == len(placed_meshes(inst))
    dg = bpy.context.evaluated_depsgraph_get()
    for ob, pm in session.placed:
        want = BLENDER_FROM_WORLD @ pm.object_matrix
        assert np.abs(np.array(ob.matrix_world) - want).max() < 1e-6 * max(1.0, np.abs(want).max())
        ev = ob.evaluated_get(dg)
        co = np.empty(3 * len(ev.data.vertices), np.float32)
        ev.data.vertices.foreach_get("co", co)
        M = np.array(ev.matrix_world)
        got = (co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]) @ BLENDER_FROM_WORLD[:3, :3]  # back to the y-up world
        expected = transform_points(pm.world_from_mesh, load_mesh(pm.mesh).vertices)
        d, _ = cKDTree(expected).query(got)
        assert d.max() < 1e-5, (pm.mesh, d.max())
        assert np.allclose(got.min(0), expected.min(0), atol=1e-5) and np.allclose(got.max(0), expected.max(0), atol=1e-5)


def test_placement_guard_fails_loudly(session, cache_dir, tmp_path, monkeypatch):
    """The guard compares Blender's matrices with the spec's: a wrong object matrix is refused."""
    import datagen.render.blender as blender

    model, inst = _sheared_instance(tmp_path)
    spec = one_model_scene(model, cache_dir)
    inst.id = 1
    spec.instances = [inst]
    real = blender.placed_meshes

    def full_matrix_on_the_object(i, parts=None):  # the pre-fix placement: everything on matrix_world
        return [type(pm)(pm.part, pm.mesh, pm.world_from_mesh, np.eye(4)) for pm in real(i, parts)]

    monkeypatch.setattr(blender, "placed_meshes", full_matrix_on_the_object)
    with pytest.raises(RuntimeError, match="off its spec"):
        session.build(spec)


def test_every_render_key_reaches_cycles_and_labels_stay_exact(session, cache_dir):
    import bpy

    model = load_model(FIXTURES / "7119")
    spec = one_model_scene(model, cache_dir, samples=2)
    spec.render = spec.render.model_copy(update=dict(
        denoise=True, denoise_quality="fast", denoise_prefilter="fast", denoise_guides=False, path_guiding=True,
        tile_size=64, persistent_data=False, bvh_spatial_splits=True, texture_limit=256, diffuse_bounces=3,
        glossy_bounces=2, transmission_bounces=5, transparent_bounces=6, light_tree=True, caustics=False,
        clamp_indirect=3.0, sampling_pattern="automatic"))
    session.build(spec)
    c, scene = bpy.context.scene.cycles, bpy.context.scene
    assert (c.denoising_quality, c.denoising_prefilter, c.denoising_input_passes) == ("FAST", "FAST", "RGB")
    assert (c.use_guiding, c.tile_size, scene.render.use_persistent_data, c.debug_use_spatial_splits) == (True, 64, False, True)
    assert (c.texture_limit_render, c.diffuse_bounces, c.glossy_bounces) == ("256", 3, 2)
    assert (c.transmission_bounces, c.transparent_max_bounces, c.use_light_tree) == (5, 6, True)
    assert not c.caustics_reflective and abs(c.sample_clamp_indirect - 3.0) < 1e-6
    assert c.sampling_pattern == "AUTOMATIC"  # neither Cycles' default nor ours
    assert (scene.world.cycles.sampling_method, scene.world.cycles.sample_map_resolution) == ("MANUAL", 1024)
    fr = session.render(spec.cameras[0])
    geom = scene_geometry(spec)
    cam = spec.cameras[0]
    d, _, p = geom.cast(np.asarray(cam.world_from_camera), np.asarray(cam.K), cam.width, cam.height)
    obj = (p > 0) | (fr.part > 0)
    assert (p == fr.part)[obj].mean() >= 0.99 and np.median(np.abs(d - fr.depth)[obj]) < 1e-3
    spec.render = spec.render.model_copy(update={"world_map_resolution": 0})
    session.build(spec)
    assert bpy.context.scene.world.cycles.sampling_method == "AUTOMATIC"


def test_own_denoiser_is_cycles_denoiser_and_fast_guides_stay_near(session, cache_dir):
    """render.denoise_prefilter_quality: Cycles writes the noisy image and its guides, the render stage
    denoises them with the library Cycles loads. On the colour's network that is Cycles' own denoiser
    up to how Cycles hands it the passes (44.5 dB apart here); the fast guide network stays as near and
    far from the noisy image; labels do not change."""
    import bpy

    from datagen.render.denoise import denoise

    spec = one_model_scene(load_model(FIXTURES / "7119"), cache_dir, samples=4, width=320, height=180)

    def render(**settings):
        spec.render = spec.render.model_copy(update={"denoise": True, **settings})
        session.build(spec)
        fr = session.render(spec.cameras[0])
        return fr, bool(bpy.context.scene.cycles.use_denoising), bool(
            bpy.context.scene.view_layers[0].cycles.denoising_store_passes)

    def psnr(a, b):
        a, b = (linear_to_srgb8(x.rgb) / 255.0 for x in (a, b))
        return 10 * np.log10(1.0 / np.mean((a - b) ** 2))

    cycles, cycles_denoises, stored = render()
    assert cycles_denoises and not stored
    high, cycles_denoises, stored = render(denoise_prefilter_quality="high")
    assert not cycles_denoises and stored
    fast, _, _ = render(denoise_prefilter_quality="fast")
    noisy, _, _ = render(denoise=False)
    _, cycles_denoises, stored = render(denoise_prefilter_quality="fast", denoise_prefilter="fast")
    assert cycles_denoises and not stored  # no accurate prefilter: no guides to clean, Cycles denoises
    print(f"PSNR against Cycles' denoiser: ours high {psnr(high, cycles):.2f}, fast guides {psnr(fast, cycles):.2f}, "
          f"noisy {psnr(noisy, cycles):.2f} dB")
    assert psnr(high, cycles) > 42.0 and psnr(fast, cycles) > 42.0
    assert psnr(noisy, cycles) < 25.0
    assert not np.array_equal(high.rgb, fast.rgb)  # the guides' network reached OpenImageDenoise
    for fr in (high, fast):
        assert np.array_equal(fr.part, cycles.part) and np.array_equal(fr.depth, cycles.depth)
    guides = (noisy.rgb, np.clip(cycles.rgb, 0, 1), 2 * np.clip(cycles.rgb, 0, 1) - 1)
    assert np.array_equal(denoise(*guides, threads=1), denoise(*guides))  # the same pixels on any thread count
    with pytest.raises(ValueError, match="HxWx3 alike"):
        denoise(noisy.rgb, noisy.rgb[:-1], noisy.rgb)


def test_indirect_detail_off_changes_only_what_bounce_rays_see(session, cache_dir):
    """render.indirect_detail=False: the procedural bump and fine octaves are left out where bounce rays land.
    Without bounces the image is the same pixels (camera rays see every detail); with them it differs a
    little (the light the room's bumped floor and walls pass on), and the labels do not change."""
    spec = one_model_scene(load_model(FIXTURES / "7119"), cache_dir, samples=4)

    def render(bounces, detail):
        spec.render = spec.render.model_copy(update={"max_bounces": bounces, "indirect_detail": detail})
        session.build(spec)
        return session.render(spec.cameras[0])

    assert np.array_equal(render(0, True).rgb, render(0, False).rgb)
    full, cheap = render(2, True), render(2, False)
    a, b = (linear_to_srgb8(x.rgb) / 255.0 for x in (full, cheap))
    psnr = 10 * np.log10(1.0 / np.mean((a - b) ** 2))
    print(f"indirect detail off against on, 2 bounces, same seed: {psnr:.2f} dB")
    assert not np.array_equal(full.rgb, cheap.rgb) and psnr > 35.0
    assert np.array_equal(full.part, cheap.part) and np.array_equal(full.depth, cheap.depth)
