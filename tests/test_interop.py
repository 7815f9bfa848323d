"""Our files read by other people's tools (OpenCV, imageio, Occupancy Networks' loader), and a
dataset that still works when copied to another folder with its asset cache moved away."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datagen.fileio import read_depth_exr, read_png
from datagen.geometry import points_in_box
from datagen.io import Dataset

from conftest import REPO

pytestmark = pytest.mark.heavy
os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")  # before cv2 is imported
cv2 = pytest.importorskip("cv2")


def test_cv2_is_a_4x_build_with_exr():
    assert cv2.__version__.startswith("4."), "opencv-python-headless 5.x reads no EXR"


def test_opencv_reads_every_frame_file_as_documented(tiny_dataset):
    refs = Dataset(tiny_dataset).frames()
    assert len(refs) == 6
    for ref in refs:
        d = ref.path
        depth = cv2.imread(str(d / "depth.exr"), cv2.IMREAD_UNCHANGED)
        ours = read_depth_exr(d / "depth.exr")
        assert depth.dtype == np.float32 and np.array_equal(depth, ours) and (ours > 0).any()
        bgr = cv2.imread(str(d / "rgb.png"), cv2.IMREAD_UNCHANGED)
        assert bgr.dtype == np.uint8 and np.array_equal(bgr[..., ::-1], read_png(d / "rgb.png"))
        part = cv2.imread(str(d / "part.png"), cv2.IMREAD_UNCHANGED)
        assert part.dtype == np.uint16 and np.array_equal(part, read_png(d / "part.png"))
        inst = cv2.imread(str(d / "instance.png"), cv2.IMREAD_UNCHANGED)
        assert inst.dtype == np.uint8 and np.array_equal(inst, read_png(d / "instance.png"))


def _freeimage():
    import ctypes.util

    return ctypes.util.find_library("freeimage") is not None


@pytest.mark.skipif(not _freeimage(), reason="Debian's libfreeimage3 is not installed (make test installs it)")
def test_imageio_freeimage_reads_the_depth(tiny_dataset):
    import imageio.v2 as iio

    refs = Dataset(tiny_dataset).frames()
    assert len(refs) == 6
    for ref in refs:
        depth = iio.imread(ref.path / "depth.exr", format="EXR-FI")
        assert depth.dtype == np.float32 and np.array_equal(depth, read_depth_exr(ref.path / "depth.exr"))


def test_lifting_part_pixels_the_opencv_way_lands_inside_their_boxes(tiny_dataset):
    """cv2.undistortPoints with our K at integer pixel coordinates, times depth: the part's
    pixels lie in its box at 1 mm, as for any OpenCV / Open3D / BOP user."""
    checked = 0
    for ref in Dataset(tiny_dataset).frames():
        meta = json.loads((ref.path / "frame.json").read_text())
        K = np.asarray(meta["camera"]["K"])
        depth = cv2.imread(str(ref.path / "depth.exr"), cv2.IMREAD_UNCHANGED)
        part = cv2.imread(str(ref.path / "part.png"), cv2.IMREAD_UNCHANGED)
        ignored = {i["id"] for i in meta["instances"] if i["ignored"]}
        for p in meta["parts"]:
            v, u = np.nonzero(part == p["id"])
            if p["instance"] in ignored or len(u) < 30:
                continue
            uv = np.stack([u, v], -1).astype(np.float64)[:, None, :]
            xy = cv2.undistortPoints(uv, K, None)[:, 0, :]
            z = depth[v, u].astype(np.float64)
            pts = np.concatenate([xy * z[:, None], z[:, None]], 1)
            b = p["box"]
            inside = points_in_box(pts, b["center"], b["rotation"], b["size"], tol=0.001).mean()
            assert inside >= 0.99, (ref.path, p["id"], inside)
            checked += 1
    assert checked >= 4


def _points_field_load(path: Path):
    """Occupancy Networks' / ConvONet's PointsField.load, as in their data/fields.py."""
    points_dict = np.load(path)
    points = points_dict["points"]
    if points.dtype == np.float16:
        points = points.astype(np.float32)
        points += 1e-4 * np.random.randn(*points.shape)
    occupancies = points_dict["occupancies"]
    occupancies = np.unpackbits(occupancies)[: points.shape[0]]
    occupancies = occupancies.astype(np.float32)
    data = {None: points, "occ": occupancies}
    data["loc"] = points_dict["loc"].astype(np.float32)
    data["scale"] = points_dict["scale"].astype(np.float32)
    return data


def test_occupancy_networks_points_field_reads_our_samples(tiny_dataset):
    from datagen.io import load_occupancy

    files = sorted(tiny_dataset.glob("assets/*/parts/*/occupancy.npz"))
    assert files
    for f in files:
        data = _points_field_load(f)
        o = load_occupancy(f)
        pts, occ = o.points, o.occupied
        assert data[None].shape == pts.shape and np.array_equal(data["occ"].astype(bool), occ)
        with np.load(f) as z:
            kind, n = z["kind"], int(z["count"])
        assert len(kind) == n and set(np.unique(kind)) == {0, 1, 2}
        uniform = pts[kind == 0].astype(np.float64)
        assert len(uniform) == n // 2 and np.abs(uniform).max() <= 0.5
        asset = json.loads((f.parents[2] / "asset.json").read_text())
        part = asset["parts"][int(f.parent.name)]
        assert np.allclose(data["loc"], part["box_closed"]["center"], atol=1e-6)
        assert np.allclose(data["scale"], part["box_closed"]["size"], atol=1e-6)


def _run(args, env):
    return subprocess.run([sys.executable, "-m", "datagen", *args], cwd=REPO, capture_output=True, text=True, env=env)


def test_a_copied_dataset_works_without_the_machine_that_made_it(tmp_path, cache_dir, manifest):
    """Generated with its own cache, then copied elsewhere and the cache moved: validate --deep
    (cache found through DATAGEN_CACHE), debug-scene and stats (no cache at all) all work,
    and no file of the copy names the old folders."""
    cache_a, made = tmp_path / "cacheA", tmp_path / "made"
    shutil.copytree(cache_dir / "procedural", cache_a / "procedural")  # the library, to save its build
    env = {**os.environ, "DATAGEN_CACHE": str(cache_a)}
    r = _run(["generate", "--config", "configs/test.yaml", "--out", str(made), "--no-progress", "--scenes", "1",
              f"cache_dir={cache_a}"], env)
    assert r.returncode == 0, r.stderr[-3000:]
    copy = tmp_path / "elsewhere" / "copy"
    shutil.copytree(made, copy)
    shutil.rmtree(made)
    cache_b = tmp_path / "cacheB"
    shutil.move(str(cache_a), str(cache_b))
    for f in copy.rglob("*"):
        if f.is_file() and f.suffix in (".json", ".txt", ".html"):
            text = f.read_text()
            assert str(cache_a) not in text and str(made) not in text and str(tmp_path) not in text, f
    r = _run(["validate", str(copy), "--deep", "--no-progress"], {**os.environ, "DATAGEN_CACHE": str(cache_b)})
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout + r.stderr[-2000:]
    nothing = {**os.environ, "DATAGEN_CACHE": str(tmp_path / "no-cache")}
    r = _run(["validate", str(copy), "--deep", "--no-progress"], nothing)
    assert r.returncode == 1 and "cannot ray-cast" in r.stdout  # says what is missing, no traceback
    scene = next((copy / "trainval").iterdir())
    r = _run(["debug-scene", str(scene), "--out", str(tmp_path / "dbg")], nothing)
    assert r.returncode == 0, r.stderr[-2000:]
    import trimesh

    glb = trimesh.load(tmp_path / "dbg" / f"trainval-{scene.name}.glb")
    spec = json.loads((scene / "scene.json").read_text())
    assert sum(len(i["parts"]) for i in spec["instances"]) <= len(glb.geometry)
    r = _run(["stats", str(copy), "--out", str(tmp_path / "rep")], nothing)
    assert r.returncode == 0 and (tmp_path / "rep" / "report.html").exists(), r.stderr[-2000:]
