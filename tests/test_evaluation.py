"""Inference pieces (kIoU, fusion, grouping) and the paper's metrics, against known answers."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torch")

from refmodel import kpf  # noqa: E402
from refmodel.metrics import chamfer_fscore, greedy_match, voc_ap  # noqa: E402

from conftest import REPO  # noqa: E402


def part(center=(0.0, 0.0, 0.0), size=(0.6, 1.0, 0.02), state=0.0, state_max=1.5, type_=1, score=0.9, embed=(0.0,)):
    """A door-like part hinged on its left edge about +y (or sliding along +z when prismatic)."""
    c = np.asarray(center, float)
    return {"score": score, "center": c, "rotation": np.eye(3), "size": np.asarray(size, float), "type": type_,
            "type_prob": np.eye(4)[type_], "axis": np.array([0.0, 1.0, 0.0]) if type_ == 1 else np.array([0.0, 0, 1.0]),
            "origin": c + [-size[0] / 2, 0, 0], "state": state, "state_max": state_max,
            "category_prob": np.eye(10)[0], "shape": np.zeros(4), "embed": np.asarray(embed, float)}


def test_kiou_of_a_part_with_itself_is_one_and_grows_with_the_opening():
    door = part()
    assert kpf.kiou(door, door) == pytest.approx(1.0, abs=1e-9)
    assert kpf.box_iou(door, door) == pytest.approx(1.0, abs=1e-9)
    # a thin door and the same door 3 cm further out: their boxes do not overlap at all, but
    # their trajectories do, and more so the further they open
    values = []
    for smax in (0.05, 0.5, 1.0, 1.5):
        a, b = part(state_max=smax), part(center=(0, 0, 0.03), state_max=smax)
        assert kpf.box_iou(a, b) == 0.0
        values.append(kpf.kiou(a, b))
    assert values[0] < values[1] < values[2] < values[3] and values[-1] > 0.5


def test_box_iou_is_exact_for_shifted_boxes():
    a = part(size=(1.0, 1.0, 1.0))
    b = part(center=(0.5, 0.0, 0.0), size=(1.0, 1.0, 1.0))
    assert kpf.box_iou(a, b) == pytest.approx(0.5 / 1.5, abs=1e-6)


def test_fusion_of_copies_returns_the_part():
    p = part(state=0.4)
    copies = [dict(p) for _ in range(5)]
    (fused,) = kpf.part_fusion(copies, T=5, tau_kiou=0.5, tau_scaled=0.1)
    for k in ("center", "size", "axis", "origin", "rotation"):
        assert np.allclose(fused[k], p[k]), k
    assert fused["state"] == pytest.approx(0.4) and fused["score"] == pytest.approx(0.9)  # 0.9 * 5 / 5
    # found more often than there were runs: the paper scales the score up, past 1 (a confidence, not a probability)
    assert kpf.part_fusion(copies, T=3, tau_kiou=0.5, tau_scaled=0.1)[0]["score"] == pytest.approx(1.5)
    # a rotation averaged from noisy copies is still a rotation (special Procrustes)
    rng = np.random.default_rng(0)
    noisy = [dict(p, rotation=kpf.Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()) for _ in range(5)]
    (f,) = kpf.part_fusion(noisy, 5, 0.5, 0.1)
    assert np.allclose(f["rotation"].T @ f["rotation"], np.eye(3), atol=1e-9) and np.linalg.det(f["rotation"]) > 0


def test_grouping_puts_parts_with_equal_embeddings_together():
    parts = [part(embed=(0.0, 0.0)), part(embed=(0.0, 0.0), score=0.5), part(embed=(5.0, 0.0)),
             part(embed=(5.0, 0.1), score=0.4)]
    g = kpf.group_instances(parts, tau_z=1.0)
    assert g[0] == g[1] and g[2] == g[3] and g[0] != g[2]


def test_chamfer_and_fscore_of_a_shifted_sheet_by_hand():
    """A square sheet in the yz plane and a copy 2 cm along x: every nearest distance is 2 cm."""
    y, z = np.meshgrid(np.linspace(0, 1, 60), np.linspace(0, 1, 60))
    gt = np.stack([np.zeros(y.size), y.ravel(), z.ravel()], 1)
    pred = gt + [0.02, 0, 0]
    cd, f = chamfer_fscore(pred, gt, tau=0.03)
    assert cd == pytest.approx(0.02, abs=1e-9) and f == 1.0
    assert chamfer_fscore(pred, gt, tau=0.01)[1] == 0.0


def test_a_duplicate_is_one_true_and_one_false_positive():
    gts = {"f": [{"ignore": False, "x": 0.0}, {"ignore": True, "x": 5.0}]}
    preds = [{"frame": "f", "score": 0.9, "x": 0.01}, {"frame": "f", "score": 0.8, "x": 0.0},
             {"frame": "f", "score": 0.7, "x": 5.0}]  # the last matches ignored ground truth: no count
    tp, fp, n_gt, pairs = greedy_match(preds, gts, lambda p, g: abs(p["x"] - g["x"]), 0.1, higher=False)
    assert tp.tolist() == [1, 0] and fp.tolist() == [0, 1] and n_gt == 1 and len(pairs) == 1
    assert voc_ap(tp, fp, n_gt) == 1.0  # the duplicate comes after full recall
    assert voc_ap(np.array([0.0, 1.0]), np.array([1.0, 0.0]), 1) == pytest.approx(0.5)


def test_boxes_moved_by_a_fraction_of_their_diameter_drop_part_map_at_that_threshold():
    from datagen.io import box_corners
    from refmodel.metrics import PART_THRESHOLDS, mean_corner_distance, per_category_ap

    rng = np.random.default_rng(0)
    gts, preds = {}, []
    for f in range(6):  # one part per frame, random boxes and categories
        c, s = rng.normal(size=3), rng.uniform(0.1, 1.0, 3)
        R = kpf.Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
        cat = ["box", "safe"][f % 2]
        gts[f] = [{"frame": f, "category": cat, "ignore": False, "size": s, "corners": box_corners(c, R, s)}]
        moved = c + 0.3 * np.linalg.norm(s) * kpf.Rotation.random(random_state=f).apply([1.0, 0, 0])
        preds.append({"frame": f, "category": cat, "score": rng.random(), "corners": box_corners(moved, R, s)})
    got = {k: per_category_ap(preds, gts, ["box", "safe"], mean_corner_distance, t, False)[1]
           for k, t in PART_THRESHOLDS.items()}
    assert got == {"@10": 0.0, "@25": 0.0, "@50": 1.0, "@70": 1.0, "@90": 1.0}


def test_a_box_turned_by_its_symmetry_and_a_good_box_scored_low_are_told_apart():
    """A part's box turned 180 degrees about its up axis fails part mAP (corners matched in order)
    and scores 0 up to the box's symmetries; a good box ranked below a bad one lowers the AP, and
    ranking by true box error restores it."""
    from datagen.io import box_corners
    from refmodel.metrics import (BOX_SYMMETRIES, agnostic_ap, mean_corner_distance, ranked_by_error,
                                  symmetric_corner_distance)

    assert len(BOX_SYMMETRIES) == 24 and np.allclose([np.linalg.det(M) for M in BOX_SYMMETRIES], 1)
    R = kpf.Rotation.from_rotvec([0.1, 0.7, -0.2]).as_matrix()
    c, s = np.array([0.3, -0.2, 2.0]), np.array([0.8, 1.2, 0.5])
    gt = {"frame": "f", "ignore": False, "size": s, "corners": box_corners(c, R, s)}
    turned = R @ kpf.Rotation.from_rotvec([0, np.pi, 0]).as_matrix()
    swapped = R @ kpf.Rotation.from_rotvec([0, np.pi / 2, 0]).as_matrix()  # x and z swap their sizes
    for Rp, sp in ((turned, s), (swapped, s[[2, 1, 0]])):
        p = {"frame": "f", "center": c, "rotation": Rp, "size": sp, "corners": box_corners(c, Rp, sp)}
        assert mean_corner_distance(p, gt) > 0.3 and symmetric_corner_distance(p, gt) == pytest.approx(0, abs=1e-9)
    off = {"frame": "f", "center": c + 0.2, "rotation": R, "size": s}
    assert symmetric_corner_distance(off, gt) == pytest.approx(
        mean_corner_distance(dict(off, corners=box_corners(c + 0.2, R, s)), gt))
    good = {"frame": "f", "score": 0.2, "corners": gt["corners"]}
    bad = {"frame": "f", "score": 0.9, "corners": box_corners(c + 5, R, s)}
    gts = {"f": [gt]}
    assert agnostic_ap([good, bad], gts, mean_corner_distance, 0.5, False)[0] == pytest.approx(0.5)
    ranked = ranked_by_error([good, bad], gts, mean_corner_distance, False)
    assert agnostic_ap(ranked, gts, mean_corner_distance, 0.5, False)[0] == 1.0


def _run(*args):
    return subprocess.run([sys.executable, "-m", "refmodel", *args], cwd=REPO, capture_output=True, text=True)


@pytest.mark.heavy
def test_the_oracle_scores_one_through_predict_and_eval(tiny_dataset, tmp_path):
    pred = tmp_path / "oracle"
    r = _run("predict", "--oracle", "--data", str(tiny_dataset), "--split", "trainval", "--out", str(pred),
             "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    r = _run("eval", "--data", str(tiny_dataset), "--pred", str(pred), "--split", "trainval", "--out", str(tmp_path / "rep"))
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert set(m["shape_map"].values()) == {1.0} and set(m["part_map"].values()) == {1.0}
    k = m["kinematics"]
    assert k["parts"] > 0 and all(k[x] == 0 or np.isnan(k[x]) for x in ("state_revolute_deg", "state_prismatic_cm",
                                                                        "oe_deg", "md_cm"))
    assert "| model | 100.00 | 100.00 | 100.00 | 100.00 | 100.00 | 100.00 |" in (tmp_path / "rep" / "metrics.md").read_text()
    # a prediction folder that misses a frame is refused in one line
    shifted = tmp_path / "shifted"
    shutil.copytree(pred, shifted)
    next(shifted.rglob("prediction.json")).unlink()
    r = _run("eval", "--data", str(tiny_dataset), "--pred", str(shifted), "--split", "trainval", "--out", str(tmp_path / "r3"))
    assert r.returncode == 2 and "is missing" in r.stderr
    # so is a ground-truth frame that cannot be read
    damaged = tmp_path / "damaged"
    shutil.copytree(tiny_dataset, damaged)
    frame = sorted(damaged.glob("trainval/*/*/frame.json"))[0]
    frame.write_bytes(b"\xff")
    r = _run("eval", "--data", str(damaged), "--pred", str(pred), "--split", "trainval", "--out", str(tmp_path / "r4"))
    assert r.returncode == 2 and r.stderr.strip() == f"error: {frame}: not UTF-8 text", r.stderr[-2000:]


def test_volume_iou_of_an_instance_of_many_parts_does_not_crash():
    """A frame predicted with no mask has instances of thousands of part meshes: each tested for
    inside points by an Embree scene of its own, more than about a thousand alive crashed eval
    (a segfault, so the check runs in a process of its own)."""
    code = """
import numpy as np, trimesh
from refmodel.evaluate import _volume_iou
geo = lambda ms: {"meshes": ms, "lo": np.min([m.bounds[0] for m in ms], 0), "hi": np.max([m.bounds[1] for m in ms], 0)}
many = geo([trimesh.creation.box(extents=(1, 1, 1)) for _ in range(1500)])
print(_volume_iou(many, geo([trimesh.creation.box(extents=(1, 1, 1))]), 4000, np.random.default_rng(0)))
shifted = geo([trimesh.creation.box(extents=(1, 1, 1)).apply_translation((0.5, 0, 0))])
print(_volume_iou(many, shifted, 4000, np.random.default_rng(0)))
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    same, shifted = map(float, r.stdout.split())
    assert same == 1.0 and shifted == pytest.approx(1 / 3, abs=0.03)


def test_inside_tests_only_the_points_in_a_meshs_bounds_and_matches_the_solids():
    """eval's volume IoU casts rays only from the points in each mesh's bounds: the answer is still
    every point's, here against two boxes' analytic insides."""
    import trimesh

    from refmodel.evaluate import inside_any

    centers, extents = np.array([[0.3, 0.0, 0.0], [-0.2, 0.1, 0.05]]), np.array([[0.2, 0.3, 0.1], [0.25, 0.1, 0.3]])
    meshes = [trimesh.creation.box(extents=e).apply_translation(c) for c, e in zip(centers, extents)]
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (20000, 3))
    solid = np.any([np.all(np.abs(pts - c) < e / 2, axis=1) for c, e in zip(centers, extents)], axis=0)
    assert solid.sum() > 200 and np.array_equal(inside_any(meshes, pts), solid)


@pytest.mark.heavy
def test_a_short_split_is_scored_here_as_its_worker_would(tiny_dataset, tmp_path, monkeypatch):
    """A split of at most FRAMES_PER_WORKER frames skips the worker process: the same metrics."""
    from refmodel import evaluate

    pred = tmp_path / "oracle"
    assert _run("predict", "--oracle", "--data", str(tiny_dataset), "--split", "test", "--out", str(pred),
                "--no-progress").returncode == 0
    _rewrite_predictions(pred, lambda k, p: p["box"].update(size=[1.15 * x for x in p["box"]["size"]]))
    here = evaluate.evaluate(tiny_dataset, pred, "test", progress=False)
    assert here["frames"] == 2 <= evaluate.FRAMES_PER_WORKER and len(set(here["shape_map"].values())) > 1, here["shape_map"]
    monkeypatch.setattr(evaluate, "FRAMES_PER_WORKER", 1)  # a worker a frame
    assert json.dumps(evaluate.evaluate(tiny_dataset, pred, "test", progress=False), sort_keys=True) == \
        json.dumps(here, sort_keys=True)


def test_adjusted_rand_index_by_hand():
    from refmodel.metrics import adjusted_rand_index as ari

    assert ari([0, 0, 1, 1], [5, 5, 7, 7]) == 1.0  # the same partition, other names
    assert ari([0, 0, 1, 1], [0, 1, 0, 1]) == pytest.approx(-0.5)  # sklearn's value for this pair
    assert ari([1, 1, 1, 1], [0, 0, 1, 1]) == 0.0  # two objects in one instance
    assert ari([1, 1], [1, 1]) == 1.0 and ari([1, 2, 3], [4, 5, 6]) == 1.0


def _rewrite_predictions(pred, change):
    for f in pred.rglob("prediction.json"):
        d = json.loads(f.read_text())
        for k, p in enumerate(d["parts"]):
            change(k, p)
        f.write_text(json.dumps(d))


@pytest.mark.heavy
def test_the_decomposition_tells_naming_and_grouping_from_finding(tiny_dataset, tmp_path):
    """Perfect boxes with wrong categories: class-agnostic part mAP 100, per-category far less, category
    accuracy 0; perfect boxes all in one instance: grouping below 1, finding untouched."""
    from refmodel.config import CATEGORIES

    oracle = tmp_path / "oracle"
    assert _run("predict", "--oracle", "--data", str(tiny_dataset), "--split", "trainval", "--out", str(oracle),
                "--no-progress").returncode == 0
    runs, first = {}, {}

    def one_instance(k, p):  # every part of a frame in one instance, named as its first (an instance has one name)
        if k == 0:
            first["category"] = p["category"]
        p.update(instance=1, category=first["category"])

    for name, change in (("named", lambda k, p: p.update(category=CATEGORIES[(CATEGORIES.index(p["category"]) + 1)
                                                                                % len(CATEGORIES)])),
                         ("grouped", one_instance)):
        pred = tmp_path / name
        shutil.copytree(oracle, pred)
        _rewrite_predictions(pred, change)
        r = _run("eval", "--data", str(tiny_dataset), "--pred", str(pred), "--split", "trainval", "--out",
                 str(tmp_path / f"rep-{name}"))
        assert r.returncode == 0, r.stderr[-2000:]
        runs[name] = json.loads((tmp_path / f"rep-{name}" / "metrics.json").read_text())
    named, grouped = runs["named"], runs["grouped"]
    assert set(named["part_map_agnostic"].values()) == {1.0} and named["part_map"]["@50"] < 0.5
    assert named["category_accuracy"]["@50"] == 0.0 and named["grouping"]["ari"] == 1.0
    assert set(named["part_map_agnostic_ranked"].values()) == set(named["part_map_agnostic_symmetric"].values()) == {1.0}
    assert set(grouped["part_map_agnostic"].values()) == {1.0} and grouped["grouping"]["ari"] < 1.0
    assert grouped["grouping"]["pred_instances_per_frame"] < grouped["grouping"]["gt_instances_per_frame"]
    assert named["recall_raw"] is None and named["recall_fused"]["@10"] == 1.0  # the oracle writes no proposals
    assert "Where the part error is" in (tmp_path / "rep-named" / "metrics.md").read_text()


def test_the_unions_benchmark_prints_what_a_union_keeps_each_way():
    """`python -m benchmarks unions` (README): in this process and in eval's replaced workers."""
    r = subprocess.run([sys.executable, "-m", "benchmarks", "unions", "--unions", "2", "--meshes", "3", "--subdivisions", "2"],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    inside, workers = [line for line in r.stdout.splitlines() if line.startswith("[unions]")]
    assert "MB kept a union" in inside and "workers replaced every" in workers
    r = subprocess.run([sys.executable, "-m", "benchmarks", "unions", "--unions", "0"], capture_output=True, text=True,
                       cwd=REPO)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()[-1]) > 0
