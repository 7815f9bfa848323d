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
from datagen.scene.spec import CameraSpec, RoomSpec, SceneSpec

from conftest import FIXTURES, needs_fixtures

pytestmark = [pytest.mark.heavy, needs_fixtures]


def one_model_scene(model, cache_dir, split="test", state=0.6, width=160, height=90, samples=4):
    inst = make_instance(model, False, np.full(3, 0.8), states={1: state})
    inst.id = 1
    room = RoomSpec([-3.0, 3.0], [-1.5, 4.0], 2.8, {"family": "concrete", "color": [0.5, 0.5, 0.5]},
                    {"family": "paint", "color": [0.8, 0.8, 0.75]})
    pool = hdr_pool(split, None, 1, cache_dir, (32, 64))
    cc = CameraConfig(width=width, height=height)
    top = max(p.box_center[1] + p.box_size[1] / 2 for p in inst.parts)
    T = look_at([0.4, top + 0.6, 2.2], [0.0, top * 0.5, 0.0])
    cam = CameraSpec("00", T.tolist(), camera_intrinsics(cc).tolist(), width, height, seed=7,
                     visibility={"1": {"visible_fraction": 1.0, "truncated_fraction": 0.0, "ignored": False}})
    spec = SceneSpec(split, 0, 0, 0, room, [inst], [cam], lighting={"hdr": pool[0], "rotation": 0.3, "strength": 1.0},
                     render={"samples": samples, "denoise": False, "adaptive_threshold": 0.0, "max_bounces": 2})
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


def test_device_choice_is_logged(session):
    assert session.device == "CPU" or session.device.split(":")[0] in ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")
