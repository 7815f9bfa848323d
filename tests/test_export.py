"""datagen export: COCO files checked with pycocotools itself; OPD's layout read the way OPD's loader and
mapper read it (their field names and shapes, from motlib/data), mapped back to our frames."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

pycocotools = pytest.importorskip("pycocotools")
h5py = pytest.importorskip("h5py")

from pycocotools import mask as mask_util  # noqa: E402
from pycocotools.coco import COCO  # noqa: E402
from pycocotools.cocoeval import COCOeval  # noqa: E402

from datagen.io import Dataset  # noqa: E402
from datagen.formats import EXPORT_STAMP  # noqa: E402

from conftest import REPO  # noqa: E402

pytestmark = pytest.mark.heavy


def datagen(*args):
    return subprocess.run([sys.executable, "-m", "datagen", *map(str, args)], cwd=REPO, capture_output=True, text=True)


@pytest.fixture(scope="module")
def coco_dir(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("coco")
    r = datagen("export", "coco", tiny_dataset, "--out", out)
    assert r.returncode == 0, r.stderr[-2000:]
    return out


def _bbox_area(mask):
    ys, xs = np.nonzero(mask)
    return [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1], int(mask.sum())


def test_coco_masks_boxes_and_areas_are_the_frames_own(tiny_dataset, coco_dir):
    files = sorted(f for f in coco_dir.glob("*.json") if f.name != EXPORT_STAMP)
    assert (coco_dir / EXPORT_STAMP).is_file()  # which dataset and format the folder holds
    assert [f.name for f in files] == ["instances_test.json", "instances_train.json", "parts_test.json",
                                       "parts_train.json"]  # no val.txt frames in the tiny dataset
    ds = Dataset(tiny_dataset)
    checked = 0
    for f in files:
        coco = COCO(str(f))
        part_level = f.name.startswith("parts")
        for img in coco.loadImgs(coco.getImgIds()):
            frame = ds.load(tiny_dataset / img["file_name"].rsplit("/", 1)[0])
            assert (img["width"], img["height"]) == (frame.rgb.shape[1], frame.rgb.shape[0])
            assert np.allclose(img["K"], frame.K) and (tiny_dataset / img["depth_file_name"]).is_file()
            anns = coco.loadAnns(coco.getAnnIds(imgIds=img["id"]))
            ids = {a["part_id"] if part_level else a["instance_id"] for a in anns}
            labels = frame.part if part_level else frame.instance
            assert ids == {int(i) for i in np.unique(labels) if i > 0}  # every labelled id, once
            for a in anns:
                want = labels == (a["part_id"] if part_level else a["instance_id"])
                assert np.array_equal(coco.annToMask(a).astype(bool), want)
                box, area = _bbox_area(want)
                assert np.allclose(a["bbox"], box) and a["area"] == area
                checked += 1
    assert checked > 20


@pytest.mark.parametrize("level", ["instances", "parts"])
def test_coco_eval_of_the_ground_truth_against_itself_is_one(coco_dir, level):
    gt = COCO(str(coco_dir / f"{level}_train.json"))
    results = [{"image_id": a["image_id"], "category_id": a["category_id"], "segmentation": a["segmentation"],
                "bbox": a["bbox"], "score": 1.0} for a in gt.loadAnns(gt.getAnnIds()) if not a["iscrowd"]]
    dt = gt.loadRes(results)
    for kind in ("segm", "bbox"):
        ev = COCOeval(gt, dt, kind)
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
        assert ev.stats[0] == pytest.approx(1.0), (kind, ev.stats[:3])


def test_ignored_instances_are_crowd_or_left_out(tiny_dataset, tmp_path):
    meta = [json.loads(f.read_text()) for f in tiny_dataset.rglob("frame.json")]
    ignored = sum(i["ignored"] and i["pixels"] > 0 for m in meta for i in m["instances"])
    assert ignored > 0  # the tiny dataset has an occluded instance: the test can fail
    counts = {}
    for mode in ("crowd", "omit"):
        r = datagen("export", "coco", tiny_dataset, "--out", tmp_path / mode, "--ignored", mode, "--level", "instance",
                    "--split", "trainval", "--split", "test")
        assert r.returncode == 0, r.stderr[-2000:]
        anns = [a for f in (tmp_path / mode).glob("instances_*.json") for a in json.loads(f.read_text())["annotations"]]
        counts[mode] = (len(anns), sum(a["iscrowd"] for a in anns))
    assert counts["crowd"][1] == ignored and counts["omit"] == (counts["crowd"][0] - ignored, 0)


@pytest.mark.parametrize("fmt", ["coco", "opd", "ditto", "paris"])
def test_an_export_into_a_dataset_is_refused_and_writes_nothing(fmt, tiny_dataset):
    """Into the dataset's own folder, Ditto's and PARIS's split folders landed among its scenes."""
    before = sorted(p.relative_to(tiny_dataset) for p in tiny_dataset.rglob("*"))
    r = datagen("export", fmt, tiny_dataset, "--out", tiny_dataset)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: --out {tiny_dataset}: a dataset's folder; an export goes in a folder of its own"], r.stderr[-2000:]
    assert sorted(p.relative_to(tiny_dataset) for p in tiny_dataset.rglob("*")) == before


def test_an_export_goes_to_its_own_folder_or_to_the_same_export_again(tiny_dataset, tmp_path):
    """Into another dataset's or format's export, both exports' files were read as one (a Ditto or
    OPD trainer loads every sample of the folder); the same export again writes the same files."""
    out = tmp_path / "coco"
    assert datagen("export", "coco", tiny_dataset, "--out", out, "--split", "test").returncode == 0
    files = {p.name: p.read_bytes() for p in out.iterdir()}
    r = datagen("export", "coco", tiny_dataset, "--out", out, "--split", "test")
    assert r.returncode == 0 and {p.name: p.read_bytes() for p in out.iterdir()} == files, r.stderr[-2000:]
    r = datagen("export", "opd", tiny_dataset, "--out", out)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: --out {out}: holds a coco export of {tiny_dataset.resolve()}; export opd of {tiny_dataset} into a "
        "folder of its own"], r.stderr[-2000:]
    other = tmp_path / "other"
    shutil.copytree(tiny_dataset, other)
    r = datagen("export", "coco", other, "--out", out, "--split", "test")
    assert r.returncode == 2 and f"holds a coco export of {tiny_dataset.resolve()}" in r.stderr, r.stderr[-2000:]
    stray = tmp_path / "stray"
    stray.mkdir()
    (stray / "notes.txt").write_text("mine")
    r = datagen("export", "coco", tiny_dataset, "--out", stray)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        f"error: --out {stray}: not empty and not an export of this dataset; export into a folder of its own"]
    assert [p.name for p in stray.iterdir()] == ["notes.txt"] and {p.name for p in out.iterdir()} == set(files)


# --- OPD ------------------------------------------------------------------------------------

MOTION_TYPE = {"rotation": 0, "translation": 1}  # OPD's motion_dataset_mapper.py
OPENGL = np.diag([1.0, -1.0, -1.0])


def load_motion_json(json_file, image_root):
    """What OPD's load_motion_json returns (detectron2's dataset dicts), written from its source."""
    coco_api = COCO(str(json_file))
    cat_ids = sorted(coco_api.getCatIds())
    id_map = {v: i for i, v in enumerate(cat_ids)}
    img_ids = sorted(coco_api.imgs.keys())
    records = []
    for img in coco_api.loadImgs(img_ids):
        rec = {"file_name": f"{image_root}/{img['file_name']}", "height": img["height"], "width": img["width"],
               "image_id": img["id"], "camera": img["camera"], "depth_file_name": img["depth_file_name"],
               "label": img["label"], "annotations": []}
        for anno in coco_api.imgToAnns[img["id"]]:
            assert anno["image_id"] == img["id"] and anno.get("ignore", 0) == 0
            obj = {k: anno[k] for k in ("iscrowd", "bbox", "category_id", "motion") if k in anno}
            segm = anno["segmentation"]
            assert isinstance(segm, dict) and not isinstance(segm["counts"], list)  # compressed RLE
            obj["segmentation"] = segm
            obj["category_id"] = id_map[obj["category_id"]]
            rec["annotations"].append(obj)
        records.append(rec)
    return records


def opd_inputs(rec, stores):
    """The mapper's image (RGB + depth from the h5 stores) and its instances' fields."""
    base, name = rec["file_name"].rsplit("/", 2)[0], rec["file_name"].rsplit("/", 2)
    folder, file_name = name[1], name[2]
    rgb_store = stores.setdefault(folder, h5py.File(f"{base}/{folder}.h5", "r"))
    depth_store = stores.setdefault("depth", h5py.File(f"{base}/depth.h5", "r"))
    rgb_names = {n.decode("utf-8"): k for k, n in enumerate(rgb_store[f"{folder}_filenames"][:])}
    depth_names = {n.decode("utf-8"): k for k, n in enumerate(depth_store["depth_filenames"][:])}
    image = np.concatenate([rgb_store[f"{folder}_images"][rgb_names[file_name]],
                            depth_store["depth_images"][depth_names[rec["depth_file_name"]]]], axis=2)
    assert image.shape == (rec["height"], rec["width"], 4)
    model_name = int(file_name.split("-")[0])  # the mapper's gt_model_name
    annos = [a for a in rec["annotations"] if a.get("iscrowd", 0) == 0]
    return image, model_name, annos


def test_opd_export_reads_as_opd_reads_it_and_maps_back_to_our_frames(tiny_dataset, tmp_path):
    out = tmp_path / "opd"
    r = datagen("export", "opd", tiny_dataset, "--out", out)
    assert r.returncode == 0, r.stderr[-2000:]
    attrs = json.loads((out / "urdf-attr.json").read_text())
    states = json.loads((out / "image_states.json").read_text())
    ds = Dataset(tiny_dataset)
    stores, checked = {}, 0
    for theirs in ("train", "valid", "test"):
        for rec in load_motion_json(out / "annotations" / f"MotionNet_{theirs}.json", out / theirs):
            _, split, scene, frame_id = rec["file_name"].rsplit("/", 1)[1].removesuffix(".png").split("-")
            frame = ds.load(tiny_dataset / split / scene / frame_id)
            image, model, annos = opd_inputs(rec, stores)
            assert np.array_equal(image[..., :3], frame.rgb)
            assert np.allclose(image[..., 3] / 1000.0, frame.depth, atol=1e-6)  # millimetres
            assert attrs[str(model)]["diameter"] > 0
            K = np.reshape(rec["camera"]["intrinsic"]["matrix"], (3, 3), order="F")  # as OPD reads it
            c2w = np.reshape(rec["camera"]["extrinsic"]["matrix"], (4, 4)).T  # as OPD's mapper reads it
            assert np.allclose(K, frame.K) and np.allclose(c2w @ np.diag([1, -1, -1, 1.0]), frame.world_from_camera,
                                                           atol=1e-6)
            moving = {p.id: p for p in frame.parts if p.joint.type != "fixed" and (frame.part == p.id).any()}
            inst = {i.id: i for i in frame.instances}
            assert {int(a["motion"]["partId"]) for a in annos} == {k for k, p in moving.items()
                                                                   if not inst[p.instance].ignored}
            for a in annos:
                p = moving[int(a["motion"]["partId"])]
                assert np.array_equal(mask_util.decode(a["segmentation"]).astype(bool), frame.part == p.id)
                assert MOTION_TYPE[a["motion"]["type"]] == (0 if p.joint.type == "revolute" else 1)
                axis = OPENGL @ np.asarray(a["motion"]["current_axis"])  # OPD's frame back to ours
                assert np.allclose(axis, p.joint.axis / np.linalg.norm(p.joint.axis), atol=1e-6)
                if p.joint.type == "revolute":
                    assert np.allclose(OPENGL @ np.asarray(a["motion"]["current_origin"]), p.joint.origin, atol=1e-6)
                st = states[rec["file_name"].rsplit("/", 1)[1].removesuffix(".png")][a["motion"]["partId"]]
                assert st["value"] == pytest.approx(p.joint.state) and st["close"] == (p.joint.state < 1e-6)
                # and our frame forward into OPD's, the other direction
                assert np.allclose(a["motion"]["current_axis"], OPENGL @ (p.joint.axis / np.linalg.norm(p.joint.axis)),
                                   atol=1e-6)
                checked += 1
    for f in stores.values():
        f.close()
    assert checked >= 3
