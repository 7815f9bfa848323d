"""The debug render and the stats report, checked against the frames they describe."""
import json
import shutil
import subprocess
from collections import Counter, defaultdict

import numpy as np
import pytest
from PIL import Image

from datagen.io import Dataset
from datagen.report.debug import PANEL_HEADER, debug_existing, overlay
from datagen.report.stats import write_report

pytestmark = pytest.mark.heavy
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def report(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    write_report(tiny_dataset, out)
    return out


def test_stats_match_a_direct_count(tiny_dataset, report):
    stats = json.loads((report / "stats.json").read_text())
    per_cat = defaultdict(lambda: {"trainval": 0, "test": 0})
    models = defaultdict(lambda: {"trainval": set(), "test": set()})
    part_counts = defaultdict(list)
    joint_types = defaultdict(set)
    frames = Counter()
    inst_per_frame = Counter()
    ignored = 0
    for f in sorted(tiny_dataset.glob("*/*/*/frame.json")):
        meta = json.loads(f.read_text())
        split = f.parts[-4]
        frames[split] += 1
        inst_per_frame[len(meta["instances"])] += 1
        for inst in meta["instances"]:
            per_cat[inst["category"]][split] += 1
            models[inst["category"]][split].add(inst["model"])
            ignored += inst["ignored"]
            arts = [p for p in meta["parts"] if p["instance"] == inst["id"] and p["joint"]["type"] != "fixed"]
            part_counts[inst["category"]].append(len(arts))
            joint_types[inst["category"]] |= {p["joint"]["type"] for p in arts}
    assert {s: v["frames"] for s, v in stats["splits"].items()} == dict(frames)
    assert stats["ignored_instances"] == ignored
    assert {int(k): v for k, v in stats["instances_per_frame"].items()} == dict(inst_per_frame)
    for cat, t in stats["categories"].items():
        assert t["instances"] == per_cat[cat]
        assert t["models"] == {s: len(v) for s, v in models[cat].items()}
        assert t["joint_types"] == sorted(joint_types[cat])
        if part_counts[cat]:
            ranked = sorted(set(part_counts[cat]), key=lambda k: (-part_counts[cat].count(k), k))  # ties: the smaller
            assert t["part_count"] == {"most_frequent": ranked[0], "min": min(part_counts[cat]),
                                       "max": max(part_counts[cat])}
        else:
            assert t["part_count"]["min"] is None and f"category {cat} has no instances" in stats["warnings"]


def test_stats_warn_about_a_model_in_both_splits(tiny_dataset, tmp_path):
    bad = tmp_path / "ds"
    shutil.copytree(tiny_dataset, bad)
    test_model = json.loads(next(bad.glob("test/*/*/frame.json")).read_text())["instances"][0]["model"]
    f = next(bad.glob("trainval/*/*/frame.json"))
    meta = json.loads(f.read_text())
    meta["instances"][0]["model"] = test_model
    f.write_text(json.dumps(meta))
    write_report(bad, tmp_path / "r")
    stats = json.loads((tmp_path / "r" / "stats.json").read_text())
    assert f"model {test_model} appears in both splits" in stats["warnings"]


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (make test installs it)")
def test_html_renders_in_headless_chromium(report, tmp_path):
    page = (report / "report.html").as_uri()
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'u'}"]
    dom = subprocess.run(flags + ["--virtual-time-budget=10000", "--dump-dom", page], capture_output=True, text=True,
                         timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    html = (report / "report.html").read_text()
    n_img = html.count("<img ")
    assert f'data-images-loaded="{n_img}/{n_img}"' in dom.stdout  # every embedded plot and frame decoded
    assert "Uncaught" not in dom.stderr
    shot = tmp_path / "shot.png"
    r = subprocess.run(flags + ["--window-size=1200,1600", f"--screenshot={shot}", page], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and shot.exists(), r.stderr[-2000:]
    px = np.asarray(Image.open(shot).convert("RGB")).astype(float)
    assert px.std() > 20 and (px < 128).mean() > 0.01  # not a blank page


def test_debug_png_draws_boxes_where_the_parts_are(tiny_dataset, tmp_path):
    ds = Dataset(tiny_dataset)
    checked = 0
    for ref in ds.frames():
        frame = ds.load(ref)
        img, colours = overlay(frame, scale=1, labels=False)
        for p in frame.parts:
            mask = frame.part == p.id
            if mask.sum() < 60 or p.joint.type != "fixed":
                continue  # base parts: their boxes are drawn in their own colour and enclose them
            drawn = np.all(img == np.array(colours[p.id], dtype=np.uint8), axis=-1) & ~np.all(
                frame.rgb == np.array(colours[p.id], dtype=np.uint8), axis=-1)
            assert drawn.sum() > 10
            vs, us = np.nonzero(drawn)
            mv, mu = np.nonzero(mask)
            # the drawn box encloses the part and overlaps it
            inside = (mu >= us.min() - 2) & (mu <= us.max() + 2) & (mv >= vs.min() - 2) & (mv <= vs.max() + 2)
            assert inside.mean() > 0.95
            assert (drawn & mask).any() or (np.abs(us[:, None] - mu[None, :10]).min() < 5)
            checked += 1
    assert checked >= 3
    scene = sorted(tiny_dataset.glob("trainval/*"))[0]
    paths = debug_existing(scene, tmp_path / "dbg")
    pngs = [p for p in paths if p.suffix == ".png"]
    assert len(pngs) == len([d for d in scene.iterdir() if d.is_dir()])
    frame = ds.load(ds.frames("trainval")[0])
    H, W = frame.depth.shape
    sheet = np.asarray(Image.open(pngs[0]).convert("RGB"))
    assert sheet.shape == (2 * (2 * H + 16 + PANEL_HEADER), 2 * 2 * W, 3)
    glb = [p for p in paths if p.suffix == ".glb"][0]
    import trimesh

    loaded = trimesh.load(glb)
    assert len(loaded.geometry) >= len(frame.parts)
