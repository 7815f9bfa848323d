"""Materials and lighting pools: split-disjoint, from folders or generated, and really rendered."""
import json

import numpy as np
import pytest
from PIL import Image

from datagen.assets.lighting import hdr_pool, irradiance, TARGET_IRRADIANCE
from datagen.fileio import read_exr_rgb, write_exr
from datagen.assets.textures import MaterialPool

from conftest import FIXTURES, needs_fixtures


def test_generated_pools_are_split_disjoint(cache_dir):
    rng = np.random.default_rng(0)
    tv, te = MaterialPool("trainval", size=64, room_size=16), MaterialPool("test", size=64, room_size=16)
    for kind in ("part", "floor", "wall", "glass"):
        a = {getattr(tv, kind)(rng).id for _ in range(300)}
        b = {getattr(te, kind)(rng).id for _ in range(300)}
        assert a and b and not (a & b)
    h_tv = hdr_pool("trainval", None, 4, cache_dir, (16, 32))
    h_te = hdr_pool("test", None, 3, cache_dir, (16, 32))
    assert not ({e.id for e in h_tv} & {e.id for e in h_te})
    assert not ({e.path for e in h_tv} & {e.path for e in h_te})
    assert {e.kind for e in h_tv} == {"sky", "overcast", "interior"}
    for e in h_tv + h_te:  # generated maps are scaled to the target irradiance
        assert irradiance(read_exr_rgb(__import__("pathlib").Path(e.path))) == pytest.approx(TARGET_IRRADIANCE, rel=1e-3)


def test_hdr_folder_is_split_by_name_and_normalised(tmp_path, cache_dir):
    d = tmp_path / "hdr"
    rng = np.random.default_rng(1)
    for k in range(12):
        d.mkdir(exist_ok=True)
        write_exr(d / f"map_{k:02d}.exr", {"RGB": (rng.random((16, 32, 3)) * (k + 1)).astype(np.float32)})
    tv = hdr_pool("trainval", str(d), 0, cache_dir)
    te = hdr_pool("test", str(d), 0, cache_dir)
    names_tv, names_te = {e.path for e in tv}, {e.path for e in te}
    assert names_tv and names_te and not (names_tv & names_te)
    assert len(names_tv | names_te) == 12
    for e in tv:
        img = read_exr_rgb(__import__("pathlib").Path(e.path))
        assert irradiance(img) * e.scale == pytest.approx(TARGET_IRRADIANCE, rel=0.05)


def test_a_damaged_cached_hdr_scale_is_computed_again(tmp_path):
    from datagen.assets.lighting import file_scale

    f = tmp_path / "map.exr"
    write_exr(f, {"RGB": (np.random.default_rng(2).random((16, 32, 3)) * 3).astype(np.float32)})
    cache = tmp_path / "cache"
    scale = file_scale(f, cache)
    (side,) = (cache / "hdri" / "scales").glob("*.json")
    for damage in (b'{"path": "map.exr", "sca', b"\xff\xfe", b"[]", b'{"scale": "x"}'):
        side.write_bytes(damage)  # a run killed mid-write, before writes were atomic, or a disk error
        assert file_scale(f, cache) == scale
        assert json.loads(side.read_text())["scale"] == scale


def _texture_library(root, n=10):
    colours = {}
    for k in range(n):
        d = root / f"Mat{k:03d}"
        d.mkdir(parents=True)
        c = tuple(int(x) for x in np.random.default_rng(k).integers(0, 256, 3))
        Image.new("RGB", (8, 8), c).save(d / f"Mat{k:03d}_Color.png")
        Image.new("L", (8, 8), 200).save(d / f"Mat{k:03d}_Roughness.png")
        Image.new("RGB", (8, 8), (128, 128, 255)).save(d / f"Mat{k:03d}_NormalGL.png")
        colours[f"Mat{k:03d}"] = c
    return colours


def test_texture_library_pools_are_split_disjoint(tmp_path):
    colours = _texture_library(tmp_path / "lib")
    rng = np.random.default_rng(0)
    tv = MaterialPool("trainval", str(tmp_path / "lib"))
    te = MaterialPool("test", str(tmp_path / "lib"))
    a = {tv.part(rng).id for _ in range(100)} | {tv.floor(rng).id for _ in range(50)}
    b = {te.part(rng).id for _ in range(100)} | {te.wall(rng).id for _ in range(50)}
    assert a and b and not (a & b)
    assert a | b <= {f"tex-{n}" for n in colours}
    spec = tv.part(rng)
    assert spec.family == "texture" and set(spec.maps) == {"color", "roughness", "normal"}


@pytest.mark.heavy
@needs_fixtures
def test_library_textures_show_on_randomized_parts(tmp_path, cache_dir):
    """trainval parts take a library texture: a pure red set must render red."""
    from datagen.assets.loader import load_model
    from datagen.export.images import linear_to_srgb8
    from datagen.render.blender import BlenderSession
    from datagen.assets.textures import MaterialSpec
    from datagen.scene.spec import PartMaterials
    from test_render import one_model_scene

    lib = tmp_path / "lib" / "Red001"
    lib.mkdir(parents=True)
    Image.new("RGB", (16, 16), (230, 10, 10)).save(lib / "Red001_Color.png")
    spec = one_model_scene(load_model(FIXTURES / "11178"), cache_dir, split="trainval", samples=8)
    mat = MaterialSpec("tex-Red001", "texture", scale=1.0, rotation=0.0, maps={"color": str(lib / "Red001_Color.png")})
    spec.part_materials = {f"1/{p.index}": PartMaterials(mat, mat) for p in spec.instances[0].parts}
    session = BlenderSession("cpu")
    try:
        session.build(spec)
        fr = session.render(spec.cameras[0])
    finally:
        session.close()
    rgb = linear_to_srgb8(fr.rgb).astype(float)[fr.part > 0]
    assert len(rgb) > 300
    r, g, b = np.median(rgb, axis=0)
    assert r > 2 * g and r > 2 * b


@needs_fixtures
def test_min_size_freezes_small_parts():
    from datagen.assets.loader import load_model
    from datagen.config import FreezeConfig

    m = load_model(FIXTURES / "11178", FreezeConfig(min_size=5.0))
    assert [p.name for p in m.parts] == ["base"]
    assert m.frozen[0]["reason"] == "smaller than 5.0 m"


def test_generation_skips_a_broken_model_and_reports_it(tmp_path, cache_dir):
    from datagen.assets.lighting import hdr_pool as pool_of
    from datagen.assets.manifest import index_models
    from datagen.assets.procedural import build_library
    from datagen.config import load_config
    from datagen.scene.sample import sample_scene

    root = tmp_path / "lib"
    build_library(root, 4, seed=3, categories=("safe",))
    man = index_models(root, "procedural")
    tv = [m for m in man.models if m.split == "trainval"]
    assert len(tv) >= 2
    urdf = root / tv[0].path / "mobility.urdf"
    urdf.write_text(urdf.read_text() + "\n<!-- edited after indexing -->\n")
    cfg = load_config(None, [f"cache_dir={cache_dir}", "assets.categories=[safe]", "camera.width=160",
                             "camera.height=90", "camera.per_scene=1"])
    pool = pool_of("trainval", None, 1, cache_dir, (16, 32))
    skipped = {}
    for i in range(8):
        s = sample_scene(cfg, man, "trainval", i, pool)
        assert all(inst.model_id != tv[0].id for inst in s.instances)
        skipped.update(s.log.skipped_models)
    assert tv[0].id in skipped and "checksum" in skipped[tv[0].id]
    json.dumps(skipped)
