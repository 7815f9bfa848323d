"""Real PartNet-Mobility models as the paper used them: category rules, alignment, the split."""
import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from datagen.assets.alignment import detect_front
from datagen.assets.loader import load_model
from datagen.assets.manifest import Manifest, index_models
from datagen.config import AssetsConfig, FreezeConfig

from conftest import FIXTURES, REPO, SHARED, needs_fixtures

MORE = SHARED / "fixtures" / "partnet_mobility_more"
RULES = AssetsConfig().rules
needs_more = pytest.mark.skipif(not MORE.is_dir(), reason=f"{MORE} is absent")

# After the freezing rules (knobs, buttons, wheels, trays, dishwasher racks labelled 'shelf',
# continuous joints) and the category rules: (category, articulated parts, joint types).
EXPECTED_MORE = {
    "100129": ("box", 2, ["revolute"]),
    "101940": ("oven", 1, ["revolute"]),
    "11361": ("trashcan", 1, ["revolute"]),
    "11709": ("refrigerator", 3, ["revolute"]),
    "11826": ("dishwasher", 1, ["revolute"]),
    "28164": ("table", 2, ["prismatic"]),
    "30238": ("table", 2, ["prismatic"]),
    "45746": ("storage", 2, ["prismatic"]),
    "46896": ("storage", 2, ["prismatic"]),
    "48381": ("storage", 2, ["revolute"]),
    "7349": ("microwave", 1, ["revolute"]),
}


@pytest.fixture(scope="module")
def more_manifest():
    if not MORE.is_dir():
        pytest.skip(f"{MORE} is absent")
    return index_models(MORE, "partnet", FreezeConfig(), rules=RULES)


@needs_more
@pytest.mark.parametrize("mid", sorted(EXPECTED_MORE))
def test_multi_part_fixtures_after_the_rules(more_manifest, mid):
    e = more_manifest.get(f"pm-{mid}")
    cat, n, types = EXPECTED_MORE[mid]
    assert (e.category, e.parts, e.joint_types) == (cat, n, types)


@needs_more
def test_every_multi_part_fixture_faces_front_or_is_listed_for_review(more_manifest):
    assert not more_manifest.skipped
    assert all(e.yaw_deg == 0 for e in more_manifest.models)  # all are modelled facing +z
    review = {r["model"]: r for r in more_manifest.review}
    assert set(review) == {"pm-100129"}  # a box with two flaps hinged on opposite sides
    assert review["pm-100129"]["status"] == "ambiguous"


@needs_fixtures
def test_a_joint_type_the_category_lacks_is_frozen_and_a_part_count_outside_the_range_skips(tmp_path):
    # 20279's drawer slides; call the table an oven (revolute only) and the drawer is frozen
    oven = tmp_path / "oven" / "20279"
    shutil.copytree(FIXTURES / "20279", oven)
    meta = json.loads((oven / "meta.json").read_text())
    (oven / "meta.json").write_text(json.dumps({**meta, "model_cat": "Oven"}))
    m = load_model(oven, FreezeConfig(), rules=RULES)
    assert not m.articulated
    assert {f["reason"] for f in m.frozen} == {"oven has no prismatic joints (the paper's table)"}
    man = index_models(oven.parent, "partnet", FreezeConfig(), rules=RULES)
    assert not man.models and "no articulated part after freezing" in man.skipped[0]["reason"]
    if not MORE.is_dir():
        return
    rules = dict(RULES)
    rules["refrigerator"] = rules["refrigerator"].model_copy(update={"parts": (1, 2)})
    root = tmp_path / "pm"
    shutil.copytree(MORE / "11709", root / "11709")
    man = index_models(root, "partnet", FreezeConfig(), rules=rules)
    assert not man.models and man.skipped[0]["kind"] == "parts"
    assert "3 articulated parts after freezing; refrigerator keeps 1-2" in man.skipped[0]["reason"]


def _turned(src, dst, yaw: str):
    shutil.copytree(src, dst)
    u = (dst / "mobility.urdf").read_text()
    turned = u.replace('rpy="1.570796326794897 0 -1.570796326794897"', f'rpy="1.570796326794897 0 {yaw}"', 1)
    assert turned != u
    (dst / "mobility.urdf").write_text(turned)
    return dst


@needs_fixtures
@pytest.mark.parametrize("mid, yaw, expected", [("11178", "0", -90.0), ("20279", "3.141592653589793", 90.0),
                                                ("7119", "-3.141592653589793", 90.0)])
def test_a_model_turned_in_its_urdf_is_detected_and_turned_back(tmp_path, mid, yaw, expected):
    """The root joint's yaw changed by a quarter turn: the front now points along x; indexing
    detects it and the manifest's yaw brings the doors and drawers back to +z."""
    root = tmp_path / "pm"
    _turned(FIXTURES / mid, root / mid, yaw)
    assert abs(detect_front(load_model(root / mid)).angle_deg + expected) < 25  # votes: doors swing partly sideways
    man = index_models(root, "partnet", FreezeConfig(), rules=RULES)
    (e,) = man.models
    assert e.yaw_deg == expected and e.front["status"] == "ok"
    m = load_model(root / mid, rules=RULES, yaw_deg=e.yaw_deg)
    base = m.parts[0].bounds()
    for p in m.articulated:  # on the front face, moving forward when opened (test_canonical_frame)
        pb = p.bounds()
        assert pb[1][2] > base.mean(0)[2] + 0.25 * (base[1][2] - base[0][2])
    assert abs(detect_front(m).angle_deg) < 25


def test_procedural_models_face_front():
    from datagen.assets.procedural import build_model
    from datagen.categories import CATEGORIES

    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        for c in CATEGORIES:
            for i in range(3):
                f = detect_front(load_model(build_model(c, i, Path(tmp)), source="procedural", rules=RULES))
                assert f.status != "ok" or f.yaw_deg == 0, (c, i, f)


def test_the_id_manifest_split_is_deterministic_disjoint_and_8_to_2():
    sys.path.insert(0, str(REPO / "scripts"))
    import id_manifest

    from datagen.assets.manifest import manifest_from_ids

    ids = SHARED / "data" / "partnet_mobility_ids.tsv"
    if not ids.exists():
        pytest.skip(f"{ids} is absent")
    rows = id_manifest.read_ids(ids)
    a, b = manifest_from_ids(rows), manifest_from_ids(list(reversed(rows)))
    assert [(e.id, e.split) for e in a.models] == [(e.id, e.split) for e in b.models]  # order of the table: no matter
    committed = Manifest.read(REPO / "assets_manifest" / "partnet_mobility.json")
    assert [(e.id, e.category, e.split) for e in committed.models] == [(e.id, e.category, e.split) for e in a.models]
    assert len({e.id for e in a.models}) == len(a.models) == len(rows)
    for cat in {e.category for e in a.models}:
        ms = [e for e in a.models if e.category == cat]
        n_test = sum(e.split == "test" for e in ms)
        assert n_test == max(1, min(len(ms) - 1, round(0.2 * len(ms)))), cat


@needs_fixtures
def test_index_against_the_reference_keeps_its_split_and_reports_the_differences(tmp_path):
    root = tmp_path / "pm"
    for d in list(FIXTURES.iterdir()) + ([MORE / "11826"] if MORE.is_dir() else []):
        (root / d.name).parent.mkdir(exist_ok=True)
        (root / d.name).symlink_to(d)
    r = subprocess.run([sys.executable, "-m", "datagen", "assets", "index", "--partnet-dir", str(root), "--out",
                        str(tmp_path / "m.json"), "--manifest", str(REPO / "assets_manifest" / "partnet_mobility.json")],
                       cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    man = json.loads((tmp_path / "m.json").read_text())
    ref = {e.id: e for e in Manifest.read(REPO / "assets_manifest" / "partnet_mobility.json").models}
    for e in man["models"]:
        if e["id"] in ref:
            assert e["split"] == ref[e["id"]].split and len(e["checksum"]) == 64
    assert man.get("unknown", []) == (["pm-11826"] if MORE.is_dir() else [])
    assert len(man["missing"]) == len(ref) - sum(e["id"] in ref for e in man["models"])
    assert "| refrigerator |" in r.stdout and (tmp_path / "m.fit.md").exists()
    assert re.search(r"\| safe \| \d+ \| \d+ \| 24/6 \|", r.stdout)


def test_train_and_val_lists(tiny_dataset, test_config, tmp_path):
    from datagen.io import Dataset
    from datagen.record import write_frame_lists
    from datagen.validate.checks import validate

    ds = tmp_path / "ds"
    shutil.copytree(tiny_dataset, ds)
    cfg = test_config.model_copy(deep=True)
    cfg.splits["trainval"].train_frames = 3
    write_frame_lists(cfg, ds)
    train, val = (ds / "train.txt").read_text().split(), (ds / "val.txt").read_text().split()
    assert len(train) == 3 and len(val) == 1 and not set(train) & set(val)
    write_frame_lists(cfg, ds)
    assert (ds / "train.txt").read_text().split() == train  # seeded
    assert [f"{r.split}/{r.scene}/{r.frame}" for r in Dataset(ds).frames("train")] == train
    assert validate(ds).ok
    (ds / "val.txt").write_text("")
    rep = validate(ds)
    assert not rep.ok and any("train.txt + val.txt differ" in str(e) for e in rep.errors)


@pytest.mark.heavy
def test_no_two_parts_of_an_instance_interpenetrate(cache_dir, tmp_path):
    """A few hundred instances of multi-part models: their articulated parts, as watertight
    meshes at the sampled states, overlap by at most a few percent of the smaller one (the
    sampler checks convex hulls; this checks the shapes themselves, by inside tests)."""
    import trimesh

    from datagen.articulation.instance import sample_instance
    from datagen.assets.procedural import build_model
    from datagen.config import AugmentConfig, ShapeConfig
    from datagen.scene.spec import SamplingLog
    from datagen.shape.cache import build_asset_shapes

    sc = ShapeConfig(occupancy_points=64)
    models = []
    for c in ("storage", "refrigerator", "box", "table", "microwave", "dishwasher"):
        for i in range(12):
            m = load_model(build_model(c, i, tmp_path / "lib"), source="procedural", rules=RULES)
            if 2 <= len(m.articulated) <= 4:
                models.append(m)
    assert len(models) >= 12
    shapes = {}
    rng = np.random.default_rng(0)
    cfg = AugmentConfig()
    log, worst, pairs = SamplingLog(), 0.0, 0
    for k in range(240):
        m = models[k % len(models)]
        inst = sample_instance(m, rng, cfg, log)
        key = (m.model_id, inst.flip)
        if key not in shapes:
            shapes[key] = build_asset_shapes(m, inst.flip, sc, cache_dir)
        meshes = []
        for p in inst.parts:
            if p.joint_type == "fixed":
                continue
            w = trimesh.load(shapes[key] / "parts" / str(p.index) / "watertight.ply", process=False)
            T = p.motion() @ np.diag(list(p.box_size) + [1.0])
            T[:3, 3] += p.motion()[:3, :3] @ np.asarray(p.box_center)
            meshes.append(w.apply_transform(T))
        for a in range(len(meshes)):
            for b in range(a + 1, len(meshes)):
                small, other = sorted((meshes[a], meshes[b]), key=lambda x: x.volume)
                lo, hi = small.bounds
                pts = rng.uniform(lo, hi, (3000, 3))
                inside = pts[small.contains(pts)]
                if len(inside):
                    worst = max(worst, float(other.contains(inside).mean()))
                pairs += 1
    assert pairs > 300
    print(f'pairs {pairs}, worst overlap {worst:.4f}, state resamples {log.state_resamples}')
    assert worst <= 0.05, worst
    assert log.state_resamples > 0  # doors did swing into each other and were redrawn


@needs_fixtures
@pytest.mark.heavy
def test_preview_of_a_manifest_marks_the_fronts(tmp_path, cache_dir):
    from PIL import Image

    root = tmp_path / "pm"
    root.mkdir()
    for mid in ("11178", "20279"):
        (root / mid).symlink_to(FIXTURES / mid)
    run = lambda *a: subprocess.run([sys.executable, "-m", "datagen", *a, f"cache_dir={cache_dir}"], cwd=REPO,  # noqa: E731
                                    capture_output=True, text=True)
    r = run("assets", "index", "--partnet-dir", str(root), "--out", str(tmp_path / "m.json"))
    assert r.returncode == 0, r.stderr[-2000:]
    r = run("assets", "preview", "--manifest", str(tmp_path / "m.json"), "--out", str(tmp_path / "sheet.png"),
            "--size", "64", "--samples", "1")
    assert r.returncode == 0, r.stderr[-2000:]
    img = np.asarray(Image.open(tmp_path / "sheet.png").convert("RGB")).astype(int)
    assert img.shape == (2 * (64 + 18), 128, 3)
    red = (img[..., 0] > 200) & (img[..., 1] < 60) & (img[..., 2] < 60)  # the front arrows
    assert red[18:82].sum() > 10 and red[100:164].sum() > 10
