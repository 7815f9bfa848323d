"""``datagen view`` and ``refmodel view``: recordings read back with rerun's own reader
(rerun.chunk.RrdReader), their entities and counts checked against the dataset and predictions."""
import json
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest

from conftest import REPO

pytestmark = pytest.mark.heavy
rr = pytest.importorskip("rerun")


def read_back(path) -> dict:
    """entity path -> {component column: [one value per logged row, in frame order]}."""
    from rerun.chunk import RrdReader

    out = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        order = np.argsort(rb.column("frame").to_numpy()) if "frame" in rb.schema.names else range(rb.num_rows)
        for name in rb.schema.names:
            if ":" in name:
                values = rb.column(name).to_pylist()
                out[chunk.entity_path][name] += [values[i] for i in order]
    return out


def _run(*argv):
    return subprocess.run([sys.executable, "-m", *map(str, argv)], capture_output=True, text=True, cwd=REPO)


def test_a_dataset_recording_holds_every_frame_camera_image_mask_cloud_box_axis_and_mesh(tiny_dataset, tmp_path):
    from datagen.io import Dataset

    out = tmp_path / "rec.rrd"
    r = _run("datagen", "view", tiny_dataset, "--out", out, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    got = read_back(out)
    ds = Dataset(tiny_dataset)
    frames = [ds.load(ref) for ref in ds.frames()]
    for entity, column in (("/world/camera", "Pinhole:image_from_camera"), ("/world/camera/rgb", "Image:buffer"),
                           ("/world/camera/depth", "DepthImage:buffer"), ("/world/camera/instance", "SegmentationImage:buffer"),
                           ("/world/camera/part", "SegmentationImage:buffer")):
        assert len(got[entity][column]) == len(frames), (entity, sorted(got[entity]))
    assert [len(c) for c in got["/world/points"]["Points3D:positions"]] == [int((f.depth > 0).sum()) for f in frames]
    assert [len(c) for c in got["/world/boxes"]["Boxes3D:centers"]] == [len(f.parts) for f in frames]
    assert [len(c) for c in got["/world/joints"]["Arrows3D:vectors"]] == [
        sum(p.joint.type != "fixed" for p in f.parts) for f in frames]
    meshes = [e for e in got if e.startswith("/world/meshes/")]
    assert {int(e.rsplit("/", 1)[1]) for e in meshes} == {p.id for f in frames for p in f.parts}
    # the first box in the world frame: the frame's camera-frame box carried by world_from_camera
    f, p = frames[0], frames[0].parts[0]
    want = f.world_from_camera[:3, :3] @ p.box.center + f.world_from_camera[:3, 3]
    assert np.allclose(got["/world/boxes"]["Boxes3D:centers"][0][0], want, atol=1e-5)
    # one scene
    r = _run("datagen", "view", tiny_dataset, "--out", tmp_path / "one.rrd", "--split", "test", "--scene", "0")
    assert r.returncode == 0 and f"{len(ds.frames('test'))} frames" in r.stdout, r.stderr[-2000:]


def test_a_prediction_recording_holds_the_ground_truth_and_the_predictions(tiny_dataset, tmp_path):
    pred = tmp_path / "pred"
    r = _run("refmodel", "predict", "--oracle", "--data", tiny_dataset, "--split", "test", "--out", pred, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((pred / "predicted.json").read_text())["frames"] == len(list(pred.rglob("prediction.json")))
    out = tmp_path / "pred.rrd"
    r = _run("refmodel", "view", pred, "--data", tiny_dataset, "--out", out)
    assert r.returncode == 0, r.stderr[-2000:]
    got = read_back(out)
    from datagen.io import Dataset

    ds = Dataset(tiny_dataset)
    counts = [len(ds.load(ref).parts) for ref in ds.frames("test")]
    assert [len(c) for c in got["/world/gt/boxes"]["Boxes3D:centers"]] == counts
    assert [len(c) for c in got["/world/pred/boxes"]["Boxes3D:centers"]] == counts  # the oracle predicts the truth
    assert got["/world/gt/boxes"]["Boxes3D:centers"] == got["/world/pred/boxes"]["Boxes3D:centers"]
    assert any(e.startswith("/world/pred/meshes/") for e in got)


def test_bad_input_is_one_line_exit_2_and_nothing_written(tiny_dataset, tmp_path):
    out = tmp_path / "x.rrd"
    for argv, says in (
            (("datagen", "view", tmp_path, "--out", out), f"error: {tmp_path}: not a dataset (no dataset.json)"),
            (("datagen", "view", tiny_dataset, "--out", out, "--scene", "99"),
             f"error: {tiny_dataset}: no scene 99 in the dataset (it has 0, 1)"),
            (("refmodel", "view", tmp_path, "--data", tiny_dataset, "--out", out),
             f"error: {tmp_path}: not a predictions folder (no prediction.json; refmodel predict --out)"),
            # a folder for --out: the recording could not replace it, and its temporary file stayed
            (("datagen", "view", tiny_dataset, "--out", tmp_path),
             f"error: --out {tmp_path}: a folder; give the recording's file name (scene.rrd)")):
        r = _run(*argv)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [says], (argv, r.stderr[-2000:])
    assert not list(tmp_path.glob("*.rrd")) and not list(tmp_path.parent.glob(".*.tmp"))
    pred = tmp_path / "oracle"
    assert _run("refmodel", "predict", "--oracle", "--data", tiny_dataset, "--split", "test", "--frames", "1",
                "--out", pred, "--no-progress").returncode == 0
    r = _run("refmodel", "view", pred, "--data", tiny_dataset, "--frames", "1", "--out", tmp_path)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: --out {tmp_path}: a folder; give the recording's file name (pred.rrd)"], r.stderr[-2000:]
    assert not list(tmp_path.parent.glob(".*.tmp"))
    # rerun-sdk missing: a module of that name that cannot be imported stands first on the path
    fake = tmp_path / "no-rerun" / "rerun"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('no rerun here')\n")
    r = subprocess.run([sys.executable, "-m", "datagen", "view", str(tiny_dataset), "--out", str(out)],
                       capture_output=True, text=True, cwd=REPO,
                       env={**__import__("os").environ, "PYTHONPATH": str(fake.parent)})
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("error: datagen view needs rerun-sdk"), \
        r.stderr[-2000:]
    assert not out.exists()
