"""A whole (tiny) dataset: determinism, the reader, the validator, interruption and resume."""
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datagen.io import Dataset
from datagen.pipeline import RunOptions, generate
from datagen.validate.checks import validate

from conftest import REPO

pytestmark = pytest.mark.heavy


def _frames(root):
    out = {}
    for f in sorted(root.glob("*/*/*/frame.json")):
        rel = f.parent.relative_to(root)
        out[str(rel)] = {n: (f.parent / n).read_bytes() for n in ("frame.json", "part.png", "instance.png", "rgb.png")}
    return out


def test_tiny_dataset_validates_deep(tiny_dataset):
    rep = validate(tiny_dataset, deep=True)
    assert rep.ok, rep.summary()
    assert rep.frames == 6 and rep.scenes == 3 and len(rep.deep) == 6
    assert max(c.depth_median_mm for c in rep.deep) < 1.0 and min(c.part_agreement for c in rep.deep) >= 0.99


def test_dataset_json_counts(tiny_dataset):
    d = json.loads((tiny_dataset / "dataset.json").read_text())
    assert d["splits"] == {"trainval": {"scenes": 2, "frames": 4}, "test": {"scenes": 1, "frames": 2}}
    assert d["seed"] == 0 and d["generator"]["name"] == "datagen" and d["config"]["camera"]["width"] == 160


def test_same_seed_same_labels_whatever_the_workers(tiny_dataset, test_config, tmp_path):
    """Same config and seed, two workers running scenes in whatever order: identical frames."""
    cfg = test_config.model_copy(deep=True)
    cfg.workers = 2
    generate(cfg, tmp_path / "b", RunOptions(progress=False))
    a, b = _frames(tiny_dataset), _frames(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) == 6
    for k in a:
        for name in ("frame.json", "part.png", "instance.png", "rgb.png"):
            assert a[k][name] == b[k][name], (k, name)


def test_compare_datasets_tells_identical_close_and_different_folders(tiny_dataset, tmp_path):
    """scripts/compare_datasets.py, which the determinism figures of docs/FITNESS.md quote."""
    script = [sys.executable, str(REPO / "scripts" / "compare_datasets.py")]
    copy = tmp_path / "copy"
    shutil.copytree(tiny_dataset, copy)
    r = subprocess.run([*script, tiny_dataset, copy], capture_output=True, text=True)
    assert r.returncode == 0 and "byte-identical" in r.stdout, r.stdout[-2000:]
    f = sorted(copy.glob("test/*/*/frame.json"))[0]
    d = json.loads(f.read_text())
    d["camera"]["K"][0][0] += 1e-11  # a number off in the last digits: close, within the default tolerance
    f.write_text(json.dumps(d))
    r = subprocess.run([*script, tiny_dataset, copy], capture_output=True, text=True)
    assert r.returncode == 0 and "1 JSON files differ only in numbers" in r.stdout, r.stdout[-2000:]
    d["camera"]["K"][0][0] += 1.0
    f.write_text(json.dumps(d))
    r = subprocess.run([*script, tiny_dataset, copy], capture_output=True, text=True)
    assert r.returncode == 1 and f"DIFFERENT {f.relative_to(copy).as_posix()}" in r.stdout, r.stdout[-2000:]
    r = subprocess.run([*script, tmp_path / "typo", copy], capture_output=True, text=True)
    assert r.returncode == 2 and "typo: not a dataset folder" in r.stderr, r.stderr


def test_other_seed_other_scenes(tiny_dataset, test_config, tmp_path):
    cfg = test_config.model_copy(deep=True)
    cfg.seed = 1
    cfg.splits = {"test": cfg.splits["test"]}
    generate(cfg, tmp_path / "c", RunOptions(progress=False, shapes=False))
    a = json.loads((tiny_dataset / "test" / "000000" / "scene.json").read_text())
    c = json.loads((tmp_path / "c" / "test" / "000000" / "scene.json").read_text())
    assert a["instances"] != c["instances"]


def test_reader_round_trip(tiny_dataset):
    from datagen.fileio import read_depth_exr
    from PIL import Image

    ds = Dataset(tiny_dataset)
    refs = ds.frames()
    assert len(refs) == 6 and {r.split for r in refs} == {"trainval", "test"}
    f = ds.load(refs[0])
    meta = json.loads((refs[0].path / "frame.json").read_text())
    assert f.rgb.shape == (90, 160, 3) and f.rgb.dtype == np.uint8
    assert np.array_equal(f.rgb, np.asarray(Image.open(refs[0].path / "rgb.png")))
    assert f.depth.dtype == np.float32 and np.array_equal(f.depth, read_depth_exr(refs[0].path / "depth.exr"))
    assert f.part.dtype == np.uint16 and f.instance.dtype == np.uint8
    assert np.allclose(f.K, meta["camera"]["K"])
    assert [p.id for p in f.parts] == [p["id"] for p in meta["parts"]]
    for p, pj in zip(f.parts, meta["parts"]):
        assert np.allclose(p.box.center, pj["box"]["center"]) and p.joint.type == pj["joint"]["type"]
        assert p.pixels == int((f.part == p.id).sum())
    pts = f.points(f.part > 0)
    assert pts.shape == ((f.part > 0).sum(), 3) and np.all(pts[:, 2] > 0)
    asset = ds.asset(f.parts[0].asset.split("/")[0])
    assert asset["parts"][0]["index"] == 0
    assert ds.part_shape_path(f.parts[0]).exists()


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_validator_rejects_corrupted_copies(tiny_dataset, tmp_path):
    frame = sorted(tiny_dataset.glob("trainval/*/*/frame.json"))[0].parent.relative_to(tiny_dataset)

    bad = _copy(tiny_dataset, tmp_path / "png")
    data = (bad / frame / "part.png").read_bytes()
    (bad / frame / "part.png").write_bytes(data[: len(data) // 2])
    rep = validate(bad)
    assert not rep.ok and any("part.png cannot be read" in str(e) for e in rep.errors)

    bad = _copy(tiny_dataset, tmp_path / "key")
    meta = json.loads((bad / frame / "frame.json").read_text())
    del meta["parts"][0]["box_closed"]
    (bad / frame / "frame.json").write_text(json.dumps(meta))
    rep = validate(bad)
    assert not rep.ok and any("missing key 'box_closed'" in str(e) for e in rep.errors)

    bad = _copy(tiny_dataset, tmp_path / "rot")
    meta = json.loads((bad / frame / "frame.json").read_text())
    R = np.asarray(meta["parts"][0]["box"]["rotation"])
    meta["parts"][0]["box"]["rotation"] = (R @ np.diag([1.0, 1.0, -1.0])).tolist()  # a reflection
    (bad / frame / "frame.json").write_text(json.dumps(meta))
    rep = validate(bad)
    assert not rep.ok and any("not a proper rotation" in str(e) for e in rep.errors)

    bad = _copy(tiny_dataset, tmp_path / "state")
    meta = json.loads((bad / frame / "frame.json").read_text())
    j = next(p for p in meta["parts"] if p["joint"]["type"] != "fixed")["joint"]
    j["state"] = j["state_max"] + 0.5
    (bad / frame / "frame.json").write_text(json.dumps(meta))
    rep = validate(bad)
    assert not rep.ok and any("outside [0, state_max" in str(e) for e in rep.errors)

    bad = _copy(tiny_dataset, tmp_path / "mask")
    from datagen.fileio import read_png, write_png

    part = read_png(bad / frame / "part.png")
    part[part > 0] = 999
    write_png(bad / frame / "part.png", part.astype(np.uint16))
    rep = validate(bad)
    assert not rep.ok and any("999" in str(e) for e in rep.errors)

    for name, parts in (("parts", 3), ("index", [{"faces": 10}])):  # a traceback in validate before
        bad = _copy(tiny_dataset, tmp_path / name)
        asset = sorted(bad.glob("assets/*/asset.json"))[0]
        info = json.loads(asset.read_text())
        info["parts"] = parts
        asset.write_text(json.dumps(info))
        rep = validate(bad)
        assert [str(e) for e in rep.errors] == [f"{asset.parent}: asset.json: 'parts' is not a list of parts, "
                                                "each with an integer 'index'"], rep.errors


def test_validate_cross_checks_each_instance_against_its_exported_asset(tiny_dataset, tmp_path):
    """scene.json's model, category and flip are its asset's, and a test model never sits in a
    trainval scene (asset.json's split is the manifest's)."""
    assert validate(tiny_dataset).ok
    scene = sorted(tiny_dataset.glob("trainval/*/scene.json"))[0].relative_to(tiny_dataset)
    ins = json.loads((tiny_dataset / scene).read_text())["instances"][0]
    for key, value in (("split", "test"), ("model", "someone-else"), ("flip", not ins["flip"])):
        bad = _copy(tiny_dataset, tmp_path / key)
        asset = bad / "assets" / ins["asset"] / "asset.json"
        info = json.loads(asset.read_text())
        info[key] = value
        asset.write_text(json.dumps(info))
        rep = validate(bad)
        want = (f"{bad / scene.parent}: instance {ins['id']}: asset {ins['asset']!r}: asset.json's {key} is "
                f"{json.dumps(value)}, the scene's")
        assert not rep.ok and any(str(e).startswith(want) for e in rep.errors), (key, rep.errors[:3])


UNREADABLE_JSON = {"not UTF-8": (b'{"split": "caf\xe9"}', "not UTF-8 text"),
                   "truncated": (b'{"split": "tes', "not valid JSON (line 1 column"),
                   "a list": (b"[1, 2]", "expected a JSON object, found list")}


@pytest.mark.parametrize("case", UNREADABLE_JSON)
def test_unreadable_json_files_are_failures_of_validate_and_skipped_by_stats(case, tiny_dataset, tmp_path):
    from datagen.report.stats import write_report

    content, reason = UNREADABLE_JSON[case]
    frame = sorted(tiny_dataset.glob("trainval/*/*/frame.json"))[0].parent.relative_to(tiny_dataset)
    scene = sorted(tiny_dataset.glob("test/*/scene.json"))[0].parent.relative_to(tiny_dataset)
    for name, file in (("frame", frame / "frame.json"), ("scene", scene / "scene.json"),
                       ("dataset", Path("dataset.json"))):
        bad = _copy(tiny_dataset, tmp_path / name)
        (bad / file).write_bytes(content)
        rep = validate(bad, deep=True)
        assert not rep.ok and any(reason in str(e) and file.name in str(e) for e in rep.errors), (name, rep.errors)
        if name == "dataset":
            continue
        _, skipped = write_report(bad, tmp_path / f"report-{name}")
        assert len(skipped) == 1 and skipped[0].startswith(f"{bad / file}: {reason}")
        stats = json.loads((tmp_path / f"report-{name}" / "stats.json").read_text())
        left = 1 if name == "frame" else len(list((tiny_dataset / scene).glob("*/frame.json")))
        assert sum(s["frames"] for s in stats["splits"].values()) == len(list(tiny_dataset.glob("*/*/*/frame.json"))) - left
        assert stats["skipped"] == skipped and f"skipped {skipped[0]}" in stats["warnings"]


@pytest.mark.parametrize("content, reason", [(b"trainval/000000/00 test/x\n", "line 1: 'test/x' is not <split>/<scene>/<frame>"),
                                             (b"\xfftrainval/000000/00\n", "not UTF-8 text")])
def test_a_damaged_frame_list_names_its_file_and_line(content, reason, tiny_dataset, tmp_path, capsys):
    from datagen.cli.main import main
    from datagen.fileio import FileError

    bad = _copy(tiny_dataset, tmp_path / "d")
    (bad / "train.txt").write_bytes(content)
    rep = validate(bad)
    assert not rep.ok and [str(e) for e in rep.errors if "train.txt" in str(e)] == [f"{bad / 'train.txt'}: {reason}"]
    with pytest.raises(FileError, match=f"^{bad / 'train.txt'}: {reason}$"):
        Dataset(bad).frames("train")
    assert main(["export", "coco", str(bad), "--out", str(tmp_path / "coco"), "--split", "train"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"error: {bad / 'train.txt'}: {reason}"]


def test_a_recorded_config_that_does_not_load_is_one_line_naming_dataset_json(tiny_dataset, tmp_path, capsys):
    """``generate --resume`` (with its own config or the recorded one) and ``merge`` read the
    config dataset.json records: one that no longer loads names the file and field."""
    from datagen.cli.main import main

    bad = _copy(tiny_dataset, tmp_path / "d")
    meta = json.loads((bad / "dataset.json").read_text())
    meta["config"]["render"]["samples"] = "many"
    (bad / "dataset.json").write_text(json.dumps(meta))
    field = f"{bad / 'dataset.json'}: field 'config': render.samples = \"many\": Input should be a valid integer"
    for argv in (["generate", "--out", str(bad), "--resume", "--no-progress"],
                 ["generate", "--config", str(REPO / "configs" / "test.yaml"), "--out", str(bad), "--resume",
                  "--no-progress"],
                 ["merge", str(tmp_path / "m"), str(bad)]):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {field}"), (argv, err)
    assert not (tmp_path / "m").exists()


def test_resume_makes_a_damaged_scene_again_as_it_was(tiny_dataset, test_config, tmp_path):
    """A scene folder damaged after its run (scene.json cut short, a frame file deleted) is
    incomplete: --resume makes it again, the same files, where it used to keep the damage."""
    out = _copy(tiny_dataset, tmp_path / "d")
    cut = sorted(out.glob("trainval/*/scene.json"))[-1]
    cut.write_text(cut.read_text()[:100])
    lost = sorted(out.glob("test/*/*/depth.exr"))[0]
    lost.unlink()
    generate(test_config, out, RunOptions(progress=False, resume=True))
    assert _frames(out) == _frames(tiny_dataset)
    for f in (cut, lost):
        assert f.read_bytes() == (tiny_dataset / f.relative_to(out)).read_bytes()
    assert validate(out, deep=True).ok


def test_deep_validation_catches_wrong_labels(tiny_dataset, tmp_path):
    bad = _copy(tiny_dataset, tmp_path / "deep")
    f = sorted(bad.glob("trainval/*/*/frame.json"))[0]
    from datagen.fileio import read_depth_exr, write_depth_exr

    d = read_depth_exr(f.parent / "depth.exr")
    write_depth_exr(f.parent / "depth.exr", np.where(d > 0, d + 0.01, 0).astype(np.float32))
    assert validate(bad).ok  # structurally fine ...
    rep = validate(bad, deep=True)  # ... but 1 cm off the geometry
    assert not rep.ok and any("depth differs" in str(e) for e in rep.errors)


@pytest.mark.parametrize("kill_at, finished_scenes", [("scene_done:1", 1), ("frame_file:7", 0)])
def test_killed_run_leaves_no_partial_scene_and_resume_completes(tiny_dataset, tmp_path, cache_dir, kill_at,
                                                                 finished_scenes):
    """SIGKILL at an exact moment (datagen/faults.py): right after the first scene is moved in,
    and half-way through the second frame's files."""
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "datagen", "generate", "--config", str(REPO / "configs" / "test.yaml"),
           "--out", str(out), "--no-progress", f"cache_dir={cache_dir}"]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env={**os.environ, "DATAGEN_KILL_AT": kill_at})
    assert r.returncode == -signal.SIGKILL
    finished = [d for d in (out / "trainval").iterdir() if not d.name.startswith(".")]
    assert len(finished) == finished_scenes
    for d in finished:  # whatever is visible is complete
        spec = json.loads((d / "scene.json").read_text())
        for c in spec["cameras"]:
            assert (d / c["id"] / "frame.json").exists() and (d / c["id"] / "rgb.png").exists()
    assert any((out / "trainval").glob(".tmp-*")) == (finished_scenes == 0)  # the half-written one is hidden
    if finished_scenes:
        r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
        assert r.returncode == 2 and "--resume" in r.stderr  # refuses to mix into an existing run
    r = subprocess.run(cmd + ["--resume"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert ("resumed" in r.stdout) == bool(finished_scenes)
    assert not list(out.glob("*/.tmp-*"))
    a, b = _frames(tiny_dataset), _frames(out)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k]["frame.json"] == b[k]["frame.json"] and a[k]["part.png"] == b[k]["part.png"]
    assert validate(out).ok
