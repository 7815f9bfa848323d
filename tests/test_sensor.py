"""The stereo sensor (config ``sensor``, docs/SENSOR.md): the matcher and the re-projection on
constructed images with known answers, real infrared renders through the pipeline checked by
``validate --deep`` (each check able to fail), colour frames that do not depend on the sensor,
the consumer reading the sensor's depth, and every refusal one line."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import REPO

SENSOR = ["sensor.kind=stereo", "sensor.resolution=[212,120]", "splits.trainval.scenes=1", "splits.test.scenes=1"]


def _generate(out, cache_dir, *over):
    from datagen.config import load_config
    from datagen.pipeline import RunOptions, generate

    cfg = load_config(REPO / "configs" / "test.yaml", [f"cache_dir={cache_dir}", *over])
    generate(cfg, out, RunOptions(progress=False))
    return out


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "datagen", *args], capture_output=True, text=True, env=env)


# ---- the parts on constructed data -------------------------------------------------------------

def test_match_recovers_a_known_disparity_on_a_textured_plane():
    """A smooth random texture and its copy shifted by 6.4 px (a fronto-parallel plane): SGBM with
    its left-right check finds 6.4 within a third of a pixel (its sub-pixel fit locks towards
    whole pixels: docs/SENSOR.md) on most of the image."""
    from scipy.ndimage import gaussian_filter

    from datagen.sensor.stereo import MatchSettings, match

    rng = np.random.default_rng(0)
    H, W, shift = 120, 200, 6.4
    tex = gaussian_filter(rng.random((H, W + 40)), 1.0)
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    xs = np.arange(W)
    left = np.stack([np.interp(xs + 20, np.arange(W + 40), row) for row in tex])
    right = np.stack([np.interp(xs + 20 + shift, np.arange(W + 40), row) for row in tex])
    d = match((left * 255).astype(np.uint8), (right * 255).astype(np.uint8), 32, MatchSettings())
    ok = d > 0
    assert ok.mean() > 0.7
    assert np.median(np.abs(d[ok] - shift)) < 0.34


def test_depth_from_disparity_and_its_range():
    from datagen.sensors import rig_for
    from datagen.sensor.stereo import disparity_to_depth

    rig = rig_for("d435", None)
    z = np.array([[0.5, 2.0, 0.05, 40.0]])
    d = rig.fx * rig.preset.baseline / z
    got = disparity_to_depth(d.astype(np.float32), rig)
    assert np.allclose(got[0, :2], z[0, :2], rtol=1e-5)
    assert (got[0, 2:] == 0).all()  # nearer than the range and farther than it: no depth


def test_align_moves_a_plane_into_the_colour_camera():
    """A plane at 2 m seen by an imager 15 mm to the left of a colour camera with another K and
    size: the aligned depth is 2 m wherever the imager saw the plane, and the imager's blind
    strip lands where the geometry puts it."""
    from datagen.sensor.stereo import align

    K_ir = np.array([[100.0, 0, 49.5], [0, 100.0, 29.5], [0, 0, 1]])
    K_rgb = np.array([[100.0, 0, 39.5], [0, 100.0, 22.5], [0, 0, 1]])
    depth = np.full((60, 100), 2.0, np.float32)
    depth[:, :30] = 0  # the imager saw nothing there
    T = np.eye(4)
    T[0, 3] = -0.015  # the imager's centre in the colour frame
    out = align(depth, K_ir, K_rgb, T, (46, 80))
    assert np.allclose(out[out > 0], 2.0)
    # the strip's edge: the imager's column 29.5 at 2 m, moved 15 mm: u = 100 (-0.2 - 0.0075) + 39.5
    u_edge = 100 * ((29.5 - 49.5) / 100 - 0.015 / 2.0) + 39.5
    assert (out[:, : int(np.floor(u_edge))] == 0).all() and (out[:, int(np.ceil(u_edge)):] > 0).all()


def test_the_pattern_and_the_imagers_are_fixed_by_the_config():
    from datagen.scene.spec import CameraSpec
    from datagen.sensors import SensorConfig
    from datagen.sensor.views import imager_cameras, infrared_settings

    cfg = SensorConfig(kind="stereo")
    assert np.array_equal(infrared_settings(cfg).pattern, infrared_settings(cfg).pattern)
    cam = CameraSpec("00", np.eye(4).tolist(), [[300.0, 0, 319.5], [0, 300.0, 179.5], [0, 0, 1]], 640, 360, seed=7)
    (left, right), projector = imager_cameras(cfg, cam)
    gap = np.asarray(right.world_from_camera)[:3, 3] - np.asarray(left.world_from_camera)[:3, 3]
    assert np.allclose(gap, [0.050, 0, 0]) and left.seed != right.seed  # the D435's baseline, own noise
    assert np.allclose(projector[:3, 3], [-0.015 + 0.025, 0, 0])


@pytest.mark.parametrize("resolution", [(848, 480), (213, 121)])
def test_the_ambient_pass_upsampled_lands_on_the_pixels_of_the_full_view(resolution):
    """The ambient pass is rendered by a smaller camera and upsampled: a plane's x (linear in the
    pixel column) seen by the small camera and upsampled is what the full camera sees, away from
    the border pixels bilinear clamps, whether or not the scale divides the size."""
    from datagen.scene.spec import CameraSpec
    from datagen.sensors import SensorConfig
    from datagen.sensor.views import ambient_camera, imager_cameras, upsampled

    cfg = SensorConfig(kind="stereo", resolution=resolution)
    cam = CameraSpec("00", np.eye(4).tolist(), [[300.0, 0, 319.5], [0, 300.0, 179.5], [0, 0, 1]], 640, 360, seed=7)
    left = imager_cameras(cfg, cam)[0][0]
    small = ambient_camera(left, cfg.ambient_scale)
    assert (small.width, small.height) == (round(left.width / 2), round(left.height / 2))

    def plane_x(c):  # world x of a plane 2 m ahead at each pixel centre, and y likewise
        K = np.asarray(c.K)
        u, v = np.meshgrid(np.arange(c.width), np.arange(c.height))
        return np.stack([(u - K[0, 2]) / K[0, 0] * 2.0, (v - K[1, 2]) / K[1, 1] * 2.0]).astype(np.float32)

    up = np.stack([upsampled(a, (left.height, left.width)) for a in plane_x(small)])
    assert np.abs(up - plane_x(left))[:, 2:-2, 2:-2].max() < 1e-4


# ---- refusals ----------------------------------------------------------------------------------

@pytest.mark.parametrize("over, key", [
    ("sensor.kind=lidar", "sensor.kind"),
    ("sensor.preset=d455", "sensor.preset"),
    ("sensor.resolution=[20,12]", "sensor.resolution"),
    ("sensor.block_size=8", "sensor.block_size"),
])
def test_a_bad_sensor_value_is_one_line_and_nothing_is_written(tmp_path, over, key):
    out = tmp_path / "ds"
    r = _cli("generate", "--config", str(REPO / "configs" / "test.yaml"), "--out", str(out), "--no-progress",
             "sensor.kind=stereo", over)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], r.stderr
    assert not out.exists()


def test_opencv_missing_is_one_line_before_anything_is_written(tmp_path):
    blocker = tmp_path / "no_cv2" / "cv2"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('cv2 blocked by the test')\n")
    import os

    env = {**os.environ, "PYTHONPATH": f"{blocker.parent}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = tmp_path / "ds"
    r = _cli("generate", "--config", str(REPO / "configs" / "test.yaml"), "--out", str(out), "--no-progress",
             "sensor.kind=stereo", env=env)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "sensor.kind" in lines[0] and "OpenCV" in lines[0], r.stderr
    assert not out.exists()


def test_the_default_records_no_sensor():
    from datagen.config import load_config

    cfg = load_config(None)
    assert not cfg.sensor.on and "sensor" not in cfg.to_json()
    assert "sensor" in load_config(None, ["sensor.kind=stereo"]).to_json()


# ---- real renders --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def sensed(tmp_path_factory, cache_dir):
    return _generate(tmp_path_factory.mktemp("sensed") / "ds", cache_dir, *SENSOR)


@pytest.mark.heavy
def test_sensor_depth_is_written_read_and_passes_the_deep_checks(sensed, tmp_path_factory, cache_dir):
    from datagen.io import Dataset
    from datagen.validate.checks import validate

    ds = Dataset(sensed)
    refs = ds.frames()
    assert refs
    for ref in refs:
        f = ds.load(ref)
        s = f.sensor_depth()
        assert s.shape == f.depth.shape and s.dtype == np.float32
        assert ((s > 0) <= (f.depth > 0)).all()
        assert (s > 0).mean() > 0.3
    assert json.loads((refs[0].path.parent / "scene.json").read_text())["sensor"]["kind"] == "stereo"
    rep = validate(sensed, deep=True)
    assert rep.ok, [str(p) for p in rep.errors]
    # the colour frames are those of the same config without a sensor, file for file
    plain = _generate(tmp_path_factory.mktemp("plain") / "ds", cache_dir, *SENSOR[2:])
    for ref in refs:
        for name in ("rgb.png", "depth.exr", "part.png", "instance.png", "frame.json"):
            a = (ref.path / name).read_bytes()
            b = (plain / ref.split / ref.scene / ref.frame / name).read_bytes()
            assert a == b, f"{ref.frame}/{name} differs with the sensor on"
    assert not list(plain.glob("*/*/*/depth_sensor.exr"))


@pytest.mark.heavy
@pytest.mark.parametrize("damage, check", [
    ("scale", "sensor_error"),
    ("phantom", "sensor_phantom"),
    ("blind", "sensor_valid"),
    ("missing", "sensor_file"),
])
def test_each_sensor_check_fails_on_a_damaged_file(sensed, tmp_path, damage, check):
    from datagen.fileio import read_depth_exr, write_depth_exr
    from datagen.validate.checks import validate

    copy = tmp_path / "ds"
    shutil.copytree(sensed, copy)
    f = sorted(copy.glob("test/*/*/depth_sensor.exr"))[0]
    d = read_depth_exr(f)
    exact = read_depth_exr(f.parent / "depth.exr")
    if damage == "scale":
        d = d * 1.5
    elif damage == "phantom":
        if (exact > 0).all():  # a frame that sees a surface everywhere: make it see nothing at one pixel
            exact[0, 0] = 0
            write_depth_exr(f.parent / "depth.exr", exact)
        d = np.where(exact > 0, d, 3.0).astype(np.float32)
    elif damage == "blind":
        d = np.where(np.arange(d.size).reshape(d.shape) % 50 == 0, d, 0).astype(np.float32)
    if damage == "missing":
        f.unlink()
    else:
        write_depth_exr(f, d.astype(np.float32))
    rep = validate(copy, deep=True)
    assert not rep.ok
    assert check in {p.check for p in rep.errors}, [str(p) for p in rep.errors]


@pytest.mark.heavy
def test_the_sensor_depth_is_the_same_on_a_second_run(sensed, tmp_path, cache_dir):
    again = _generate(tmp_path / "ds", cache_dir, *SENSOR, "splits.trainval.scenes=0")
    for f in sorted(again.glob("test/*/*/depth_sensor.exr")):
        assert f.read_bytes() == (sensed / f.relative_to(again)).read_bytes()


@pytest.mark.heavy
def test_the_reference_model_reads_the_sensor_depth(sensed, tiny_dataset):
    pytest.importorskip("torch")
    from refmodel.config import RefConfig, with_overrides
    from refmodel.data import DataError, FrameDataset, SegmentDataset

    exact = with_overrides(RefConfig(), ["data.points=256", "data.mask=gt"])
    sensor = with_overrides(exact, ["data.depth=sensor"])
    a = FrameDataset(sensed, "test", exact, train=False)[0]
    b = FrameDataset(sensed, "test", sensor, train=False)[0]
    assert not np.allclose(a["xyz"], b["xyz"])
    f = FrameDataset(sensed, "test", sensor, train=False)
    frame = f.load(f.refs[0])
    assert np.array_equal(frame.depth, frame.sensor_depth())
    SegmentDataset(sensed, "test", sensor, train=False)[0]
    with pytest.raises(DataError, match="depth_sensor.exr"):
        FrameDataset(tiny_dataset, "test", sensor, train=False)[0]


@pytest.mark.heavy
def test_the_sensor_benchmark_prints_its_figures():
    r = subprocess.run([sys.executable, "-m", "benchmarks", "sensor", "--config", str(REPO / "configs" / "test.yaml"),
                        "--set", "sensor.resolution=[212,120]"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "of the colour render" in r.stdout and "inverse-depth error" in r.stdout


@pytest.mark.heavy
def test_the_render_settings_sweep_prints_a_row_for_each_setting():
    from benchmarks.sensor import SWEEP

    r = subprocess.run([sys.executable, "-m", "benchmarks", "sensor", "--sweep", "--config",
                        str(REPO / "configs" / "test.yaml"), "--set", "sensor.resolution=[212,120]"],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    table = lines[lines.index(next(x for x in lines if x.startswith("| infrared render |"))) + 2:]
    assert [line.split(" | ")[0][2:] for line in table] == [label for label, _ in SWEEP]
    valid = [float(line.split(" | ")[1].rstrip("%")) for line in table]
    assert all(0 < v <= 100 for v in valid)


@pytest.mark.heavy
def test_a_model_trained_on_sensor_depth_is_scored_on_either_depth(sensed, tmp_path):
    """The rows of issue 46's gap: train on the sensor's depth, predict and score on the sensor's
    and on the exact; predicted.json and metrics.json say which depth each row read."""
    pytest.importorskip("torch")

    def refmodel(*args):
        r = subprocess.run([sys.executable, "-m", "refmodel", *args], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-3000:]

    run = tmp_path / "run"
    refmodel("train", "--config", str(REPO / "configs" / "model" / "cpu-tiny.yaml"), "--data", str(sensed), "--out",
             str(run), "--no-progress", "train.max_steps=2", "data.depth=sensor")
    got = {}
    for depth in ("sensor", "exact"):
        pred, ev = tmp_path / f"pred-{depth}", tmp_path / f"eval-{depth}"
        refmodel("predict", "--checkpoint", str(run / "checkpoint.pt"), "--data", str(sensed), "--split", "test",
                 "--out", str(pred), "--no-progress", "--mask", "gt", f"data.depth={depth}")
        refmodel("eval", "--data", str(sensed), "--pred", str(pred), "--split", "test", "--out", str(ev))
        got[depth] = json.loads((ev / "metrics.json").read_text())["depth"]
    assert got == {"sensor": {"source": "sensor", "trained": "sensor"}, "exact": {"source": "exact", "trained": "sensor"}}


@pytest.mark.heavy
def test_the_sensor_figures_script_writes_its_tables_and_pictures(sensed, tmp_path, tiny_dataset):
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "sensor_figures.py"), str(sensed), "--images",
                        str(tmp_path / "pics"), "--pictures", "2"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "| distance (m) |" in r.stdout and "left band" in r.stdout and "occlusion edges" in r.stdout
    assert len(list((tmp_path / "pics").glob("sensor-*.jpg"))) == 2
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "sensor_figures.py"), str(tiny_dataset)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "depth_sensor.exr" in r.stderr
