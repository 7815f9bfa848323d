"""The reference model's pieces against independent computations, and training on real data."""
import itertools
import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from refmodel.boxes import corners, rotation_from_6d, rotation_to_6d  # noqa: E402
from refmodel.config import LOSS_TERMS, ConfigError, load_ref_config  # noqa: E402
from refmodel.matcher import hungarian_match, match_cost  # noqa: E402
from refmodel.ops import ball_query, furthest_point_sample, furthest_point_sample_plain  # noqa: E402

from conftest import REPO  # noqa: E402

TINY = REPO / "configs" / "model" / "cpu-tiny.yaml"


def brute_fps(x: np.ndarray, n: int) -> list[int]:
    idx, d = [0], np.full(len(x), np.inf)
    for _ in range(n - 1):
        d = np.minimum(d, ((x - x[idx[-1]]) ** 2).sum(1))
        idx.append(int(np.argmax(d)))
    return idx


def test_furthest_point_sampling_matches_brute_force():
    x = torch.rand(3, 500, 3, generator=torch.Generator().manual_seed(0))
    got = furthest_point_sample(x, 40)
    assert torch.equal(got, furthest_point_sample_plain(x, 40))  # the in-place loop and the plain one
    for b in range(3):
        assert got[b].tolist() == brute_fps(x[b].numpy().astype(np.float64), 40)


def test_ball_query_matches_brute_force():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 300, 3, generator=g)
    centres = x[:, :20]
    got = ball_query(x, centres, 0.15, 8, chunk=7)  # chunks of 7 centres: the chunking is tested too
    for b in range(2):
        for m in range(20):
            d = ((x[b] - centres[b, m]) ** 2).sum(-1)
            inside = torch.nonzero(d <= 0.15 ** 2).flatten().tolist()[:8]
            want = inside + [inside[0]] * (8 - len(inside))
            assert got[b, m].tolist() == want


def test_6d_rotations_are_proper_and_round_trip():
    x = torch.randn(100, 6, generator=torch.Generator().manual_seed(2))
    R = rotation_from_6d(x)
    eye = torch.eye(3).expand(100, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-5) and torch.allclose(torch.det(R), torch.ones(100), atol=1e-5)
    assert torch.allclose(rotation_from_6d(rotation_to_6d(R)), R, atol=1e-5)
    assert torch.allclose(R[..., 0], torch.nn.functional.normalize(x[:, :3], dim=-1), atol=1e-5)  # first column kept


def test_a_part_field_becomes_a_closed_outward_mesh_where_it_crosses_the_level():
    from refmodel.inference import field_mesh

    n = 32
    g = (np.arange(n) + 0.5) / n - 0.5
    x, y, z = np.meshgrid(g, g, g, indexing="ij")
    ball = 0.3 - np.sqrt(x ** 2 + y ** 2 + z ** 2)  # inside above 0: a ball of radius 0.3
    m = field_mesh(ball, 0.0)
    assert m.is_volume and abs(m.volume / (4 / 3 * np.pi * 0.3 ** 3) - 1) < 0.02
    assert np.allclose(m.bounds, [[-0.3] * 3, [0.3] * 3], atol=0.01)
    cube = field_mesh(np.ones((n, n, n)) + (x > 0), 1.5)  # the half x > 0, closed at the cube's face by the padding
    assert cube.is_volume and abs(cube.volume - 0.5) < 0.02 and cube.bounds[1, 0] > 0.49
    assert field_mesh(ball, 1.0) is None and field_mesh(ball, -1.0) is None  # no crossing: no mesh


def test_matcher_finds_the_cheapest_assignment():
    g = torch.Generator().manual_seed(3)
    for trial in range(10):
        Q, G = 6, 4
        pc, tc = torch.randn(Q, 3, generator=g), torch.randn(G, 3, generator=g)
        R = rotation_from_6d(torch.randn(Q + G, 6, generator=g))
        s = torch.rand(Q + G, 3, generator=g) + 0.1
        pk, tk = corners(pc, R[:Q], s[:Q]), corners(tc, R[Q:], s[Q:])
        prob = torch.rand(Q, 4, generator=g).softmax(-1)
        types = torch.randint(0, 3, (G,), generator=g)
        C = match_cost(pk, pc, prob, tk, tc, types)
        # one entry by hand: 8 mean-corner L1 + 10 centre L1 - p(type) + 5 p(background)
        hand = (8 * (pk[1] - tk[2]).abs().sum(-1).mean() + 10 * (pc[1] - tc[2]).abs().sum() - prob[1, types[2]]
                + 5 * prob[1, 3])
        assert torch.isclose(C[1, 2], hand, atol=1e-5)
        (q, t), = hungarian_match({"corners": pk[None], "center": pc[None], "type_prob": prob[None]},
                                  [{"corners": tk, "center": tc, "type": types}])
        best = min(sum(float(C[perm[j], j]) for j in range(G)) for perm in itertools.permutations(range(Q), G))
        assert sorted(t.tolist()) == list(range(G)) and len(set(q.tolist())) == G
        assert float(C[q, t].sum()) == pytest.approx(best, abs=1e-5)


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="model.dec_layers = 0"):
        load_ref_config(TINY, ["model.dec_layers=0"])
    with pytest.raises(ConfigError, match="unknown key 'model.widht'"):
        load_ref_config(TINY, ["model.widht=3"])
    with pytest.raises(ConfigError, match=r'train.max_steps = "\[1,"'):
        load_ref_config(TINY, ["train.max_steps=[1,"])


def test_loss_weights_scale_their_terms_in_the_total_and_the_log_keeps_them_unweighted(tiny_dataset, tiny_cfg):
    from refmodel.criterion import Criterion
    from refmodel.data import FrameDataset, collate
    from refmodel.model import PartDetector

    batch = collate([FrameDataset(tiny_dataset, "train", tiny_cfg, train=True)[i] for i in range(2)])
    torch.manual_seed(0)
    model = PartDetector(tiny_cfg.model).eval()
    with torch.no_grad():
        out = model(batch["xyz"], batch["features"], refine_all=True)
    results = {}
    for weights in ({}, {"category": 5.0, "rotation": 0.0}):
        torch.manual_seed(1)  # the shape decoder's point draw
        total, terms = Criterion(load_ref_config(TINY, [f"loss.weights={json.dumps(weights)}"]))(model, out, batch)
        results[json.dumps(weights)] = (float(total.detach()), terms)
    (plain, t0), (weighted, t1) = results.values()
    assert t0 == {**t1, "total": t0["total"]}  # every logged term the same, unweighted
    assert {k.split("/")[-1] for k in t0} - {"total"} == set(LOSS_TERMS)  # loss.weights' names: the criterion's
    assert t0["category"] > 0.1 and t0["rotation"] > 0.01
    assert weighted == pytest.approx(plain + 4 * t0["category"] - t0["rotation"], rel=1e-5)
    with pytest.raises(ConfigError, match="categry"):
        load_ref_config(TINY, ["loss.weights={categry: 5}"])


def test_queries_start_from_zeros_as_the_paper_or_from_the_encoder_feature_at_their_point():
    from refmodel.model import PartDetector
    from refmodel.ops import furthest_point_sample, gather

    xyz = torch.rand(2, 600, 3, generator=torch.Generator().manual_seed(3)) * 2
    rgb = torch.rand(2, 600, 3, generator=torch.Generator().manual_seed(4))
    assert load_ref_config(REPO / "configs" / "model" / "paper.yaml").model.query_init == "zeros"
    for init in ("zeros", "encoder"):
        torch.manual_seed(0)
        model = PartDetector(load_ref_config(TINY, [f"model.query_init={init}"]).model).eval()
        seen = []
        model.decoder.register_forward_pre_hook(lambda m, args: seen.append(args[0]))
        with torch.no_grad():
            enc = model.encode(xyz, rgb)
            model.decode(enc, 16, torch.tensor([5]))
        at_points = gather(enc["features"], furthest_point_sample(enc["xyz"], 16, torch.tensor([5])))
        assert torch.equal(seen[0], at_points if init == "encoder" else torch.zeros_like(at_points))


def test_warm_up_in_steps_holds_whatever_the_number_of_frames():
    from refmodel.train import Schedule

    by_epoch = load_ref_config(TINY, ["train.batch=4", "train.max_steps=450", "train.warmup_epochs=1"]).train
    assert [Schedule.of(n, by_epoch, 1).warmup for n in (30, 480, 4000)] == [7, 120, 225]  # at most half the run
    fixed = load_ref_config(TINY, ["train.batch=4", "train.max_steps=450", "train.warmup_steps=20"]).train
    assert [Schedule.of(n, fixed, 1).warmup for n in (30, 480, 4000)] == [20, 20, 20]


@pytest.fixture(scope="module")
def tiny_cfg():
    return load_ref_config(TINY)


def _part_points(sample, frame):
    """The sample's points grouped by the part id of their pixel (part.png)."""
    ids = frame.part[sample["pixels"][:, 0], sample["pixels"][:, 1]]
    return {int(i): sample["xyz"][ids == i] for i in np.unique(ids) if i > 0}


def _inside(points, t, j, tol):
    local = (points - t["center"][j]) @ t["rotation"][j]
    return (np.abs(local) <= t["size"][j] / 2 + tol).all(1)


@pytest.mark.heavy
def test_lifted_points_lie_in_their_part_boxes(tiny_dataset, tiny_cfg):
    from refmodel.config import with_overrides
    from refmodel.data import FrameDataset

    ds = FrameDataset(tiny_dataset, "trainval", with_overrides(tiny_cfg, ["data.mask=gt"]), train=False)
    checked = 0
    for i in range(len(ds)):
        s, frame = ds[i], ds.load(ds.refs[i])
        t = s["targets"]
        ids = [p.id for p in frame.parts]
        for pid, pts in _part_points(s, frame).items():
            j = ids.index(pid)
            if t["ignore"][j] or len(pts) < 20:
                continue
            assert _inside(pts, t, j, 0.005).mean() >= 0.98
            checked += 1
        assert np.allclose(s["xyz"].mean(0), 0, atol=1e-4)  # zero-centred
        assert not any(t["ignore"][ids.index(pid)] for pid in _part_points(s, frame))  # foreground mask
    assert checked >= 4


@pytest.mark.heavy
def test_augmented_samples_keep_points_and_targets_together(tiny_dataset, tiny_cfg):
    """Rotation about the floor normal, scaling, colour and centring move boxes, axes and
    origins with the points: a rotated cloud's boxes rotate with it."""
    from refmodel.config import with_overrides
    from refmodel.data import FrameDataset

    cfg = with_overrides(tiny_cfg, ["data.augment.depth_noise=false", "data.augment.mask_noise=false", "data.mask=gt"])
    plain = FrameDataset(tiny_dataset, "trainval", cfg, train=False)
    aug = FrameDataset(tiny_dataset, "trainval", cfg, train=True)
    moved = 0
    for i in range(len(aug)):
        s, s0, frame = aug[i], plain[i], aug.load(aug.refs[i])
        t, t0 = s["targets"], s0["targets"]
        ids = [p.id for p in frame.parts]
        for pid, pts in _part_points(s, frame).items():
            j = ids.index(pid)
            if len(pts) >= 20:
                assert _inside(pts, t, j, 0.005).mean() >= 0.98
        R, k = s["rotation"], float(s["scale"])
        assert np.allclose(t["size"], k * t0["size"], atol=1e-5)
        assert np.allclose(t["rotation"], R[None] @ t0["rotation"], atol=1e-5)
        moving = t["type"] > 0
        assert np.allclose(t["axis"][moving], t0["axis"][moving] @ R.T, atol=1e-5)
        prismatic = t["type"] == 2
        assert np.allclose(t["state"][prismatic], k * t0["state"][prismatic], atol=1e-6)
        assert np.allclose(t["state"][~prismatic], t0["state"][~prismatic])
        moved += not np.allclose(R, np.eye(3), atol=1e-3)
    assert moved >= 2
    a, b = aug[0], aug[0]
    assert np.array_equal(a["xyz"], b["xyz"])  # a sample is the same whoever loads it ...
    aug.epoch = 1
    assert not np.array_equal(a["xyz"], aug[0]["xyz"])  # ... and changes with the epoch


def _refmodel(*args):
    return subprocess.run([sys.executable, "-m", "refmodel", *args], cwd=REPO, capture_output=True, text=True)


@pytest.fixture(scope="module")
def overfit_run(tiny_dataset, tmp_path_factory):
    """cpu-tiny memorizing the tiny dataset's 4 trainval frames in 300 steps (a few minutes of
    CPU): augmentations off and a higher learning rate, so memorizing is what is measured
    (with them the loss falls to ~0.5 of its start, too close to the bar to tell)."""
    run = tmp_path_factory.mktemp("overfit")
    r = _refmodel("train", "--config", str(TINY), "--data", str(tiny_dataset), "--out", str(run), "--no-progress",
                  "train.frames=4", "train.max_steps=300", "train.log_every=20", "train.checkpoint_every=100",
                  "train.lr=2e-3", "train.grad_clip=1.0", "data.augment.depth_noise=false", "data.augment.color=false",
                  "data.augment.mask_noise=false", "data.augment.scale=0", "data.augment.rotate_deg=0")
    assert r.returncode == 0, r.stderr[-3000:]
    return run


@pytest.mark.heavy
def test_training_on_four_frames_halves_the_loss(overfit_run, tiny_dataset):
    log = [json.loads(line) for line in (overfit_run / "log.jsonl").read_text().splitlines()]
    assert [e["step"] for e in log] == list(range(20, 301, 20))
    first, last = log[0]["total"], np.mean([e["total"] for e in log[-2:]])
    assert last < 0.5 * first, (first, last)
    assert {"corners_rot", "rotation", "type", "category", "occupancy", "instance", "unrefined_axis"} <= set(log[-1])


@pytest.mark.heavy
def test_the_overfit_model_beats_an_untrained_one_on_its_frames(overfit_run, tiny_dataset, tmp_path):
    """predict (query oversampling + part fusion, meshes, --vis) and eval on the 4 training frames."""
    untrained = tmp_path / "untrained"
    r = _refmodel("train", "--config", str(TINY), "--data", str(tiny_dataset), "--out", str(untrained), "--no-progress",
                  "train.frames=4", "train.max_steps=1", "train.lr=1e-12", "train.min_lr=1e-12")
    assert r.returncode == 0, r.stderr[-3000:]
    scores = {}
    for name, run in (("overfit", overfit_run), ("untrained", untrained)):
        pred = tmp_path / f"pred-{name}"
        r = _refmodel("predict", "--checkpoint", str(run / "checkpoint.pt"), "--data", str(tiny_dataset), "--split",
                      "trainval", "--frames", "4", "--out", str(pred), "--no-progress", "--vis", "infer.runs=3",
                      "--mask", "gt")
        assert r.returncode == 0, r.stderr[-3000:]
        r = _refmodel("eval", "--data", str(tiny_dataset), "--pred", str(pred), "--split", "trainval", "--frames", "4",
                      "--out", str(tmp_path / f"eval-{name}"), "--name", name)
        assert r.returncode == 0, r.stderr[-3000:]
        scores[name] = json.loads((tmp_path / f"eval-{name}" / "metrics.json").read_text())
    assert scores["overfit"]["part_map"]["@70"] > scores["untrained"]["part_map"]["@70"] + 0.1, scores
    files = sorted((tmp_path / "pred-overfit").rglob("prediction.json"))
    assert len(files) == 4 and all((f.parent / "prediction.png").exists() for f in files)
    parts = [p for f in files for p in json.loads(f.read_text())["parts"]]
    assert parts and all({"score", "category", "instance", "box", "joint", "mesh"} <= set(p) for p in parts)
    # every query of the 3 runs before fusion, and their recall: fusion only ever drops boxes
    with np.load(files[0].parent / "proposals.npz") as z:
        assert z["center"].shape == (3 * 64, 3) and z["rotation"].shape == (3 * 64, 3, 3)
    m = scores["overfit"]
    assert all(m["recall_raw"][k] >= m["recall_fused"][k] for k in m["recall_raw"])


@pytest.mark.heavy
def test_training_resumes_from_its_checkpoint(overfit_run, tiny_dataset, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(overfit_run, run)
    r = _refmodel("train", "--config", str(TINY), "--data", str(tiny_dataset), "--out", str(run), "--no-progress",
                  "--resume", "train.frames=4", "train.max_steps=320", "train.log_every=20")
    assert r.returncode == 0, r.stderr[-3000:]
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == 320 and len(log) == 16


def test_snapshots_keep_the_checkpoint_of_their_steps(tiny_dataset, tmp_path):
    """train.snapshots=[1,2] of a 3-step run keeps checkpoint-1.pt and -2.pt; the first holds what a
    1-step run of the same seed ends with (no warm-up: both steps take the same learning rate)."""
    import torch

    common = ["--config", str(TINY), "--data", str(tiny_dataset), "--no-progress", "train.frames=4",
              "train.warmup_epochs=0", "data.workers=0"]
    r = _refmodel("train", *common, "--out", str(tmp_path / "a"), "train.max_steps=3", "train.snapshots=[1,2]")
    assert r.returncode == 0, r.stderr[-3000:]
    r = _refmodel("train", *common, "--out", str(tmp_path / "b"), "train.max_steps=1")
    assert r.returncode == 0, r.stderr[-3000:]
    assert sorted(p.name for p in (tmp_path / "a").glob("*.pt")) == ["checkpoint-1.pt", "checkpoint-2.pt",
                                                                     "checkpoint.pt"]
    load = lambda p: torch.load(p, map_location="cpu", weights_only=True)  # noqa: E731
    a = {k: load(tmp_path / "a" / f"checkpoint{k}.pt") for k in ("-1", "-2", "")}
    assert [a[k]["step"] for k in ("-1", "-2", "")] == [1, 2, 3]
    one = load(tmp_path / "b" / "checkpoint.pt")["model"]
    assert all(torch.equal(one[k], a["-1"]["model"][k]) for k in one)
    moved = lambda x, y: any(not torch.equal(x[k], y[k]) for k in x)  # noqa: E731
    assert moved(a["-1"]["model"], a["-2"]["model"]) and moved(a["-2"]["model"], a[""]["model"])
    r = _refmodel("train", *common, "--out", str(tmp_path / "c"), "train.snapshots=[0]")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "train.snapshots" in r.stderr, r.stderr


def test_a_run_paused_and_resumed_is_the_run_never_paused(tiny_dataset, tmp_path):
    """train.pause_at=1 of a 3-step schedule stops after step 1 (mid-epoch: 2 steps an epoch of
    4 frames), keeping the schedule; --resume then ends with the uninterrupted run's checkpoint,
    bit for bit (dropout's random stream is the checkpoint's, the loader draws from its own), though
    the uninterrupted run loads its frames in the training process and the paused one in a loader's."""
    import torch

    common = ["--config", str(TINY), "--data", str(tiny_dataset), "--no-progress", "train.frames=4",
              "train.max_steps=3"]
    r = _refmodel("train", *common, "--out", str(tmp_path / "whole"), "data.workers=0")
    assert r.returncode == 0, r.stderr[-3000:]
    common.append("data.workers=1")
    r = _refmodel("train", *common, "--out", str(tmp_path / "paused"), "train.pause_at=1")
    assert r.returncode == 0 and "trained 1 steps of 3 (train.pause_at" in r.stdout, (r.stdout, r.stderr[-3000:])
    load = lambda p: torch.load(p / "checkpoint.pt", map_location="cpu", weights_only=True)  # noqa: E731
    assert load(tmp_path / "paused")["step"] == 1
    r = _refmodel("train", *common, "--out", str(tmp_path / "paused"), "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    whole, paused = load(tmp_path / "whole"), load(tmp_path / "paused")
    assert paused["step"] == whole["step"] == 3
    assert all(torch.equal(whole["model"][k], paused["model"][k]) for k in whole["model"])
    moments = lambda s: [v for st in s["optimizer"]["state"].values() for v in st.values()]  # noqa: E731
    assert all(torch.equal(a, b) for a, b in zip(moments(whole), moments(paused)))
    rows = [{r["step"]: r["lr"] for r in map(json.loads, (tmp_path / d / "log.jsonl").read_text().splitlines())}
            for d in ("whole", "paused")]
    assert sorted(rows[1]) == [1, 3] and rows[1][3] == rows[0][3]  # a row at the pause; the schedule's learning rate


def test_bad_input_is_one_line_and_exit_2(tmp_path, tiny_dataset):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "refmodel", *args], cwd=REPO, capture_output=True, text=True)

    r = run("train", "--config", str(TINY), "--data", str(tmp_path), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "dataset.json is missing" in r.stderr and "Traceback" not in r.stderr
    r = run("train", "--config", str(TINY), "--data", str(tiny_dataset), "--out", str(tmp_path / "o"), "train.split=val")
    assert r.returncode == 2 and "split 'val' has no frames" in r.stderr
    r = run("train", "--config", str(TINY), "--data", str(tiny_dataset), "--out", str(tmp_path / "o"), "model.dec_lyers=2")
    assert r.returncode == 2 and "unknown key 'model.dec_lyers'" in r.stderr
    broken = tmp_path / "broken"
    shutil.copytree(tiny_dataset, broken)
    frame = sorted(broken.glob("trainval/*/*/frame.json"))[0]
    frame.write_text(frame.read_text()[:50])
    for workers in (0, 1):  # a loader process's error reaches the trainer wrapped in its traceback
        r = run("train", "--config", str(TINY), "--data", str(broken), "--out", str(tmp_path / f"b{workers}"),
                f"data.workers={workers}", "train.max_steps=2", "--no-progress")
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"error: {frame}: not valid JSON"), r.stderr
    shapes = tmp_path / "shapes"
    shutil.copytree(tiny_dataset, shapes)
    for f in shapes.glob("assets/*/parts/*/occupancy.npz"):
        f.write_bytes(f.read_bytes()[:100])
    r = run("train", "--config", str(TINY), "--data", str(shapes), "--out", str(tmp_path / "s"), "data.workers=1",
            "train.max_steps=2", "--no-progress")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and re.fullmatch(
        f"error: {re.escape(str(shapes))}/assets/[^/]+/parts/\\d+/occupancy.npz: cannot be read \\(BadZipFile: .*\\)",
        lines[0]), r.stderr
    listed = tmp_path / "listed"
    shutil.copytree(tiny_dataset, listed)
    (listed / "train.txt").write_text("trainval/000000/00\ntrainval/000000\n")
    r = run("train", "--config", str(TINY), "--data", str(listed), "--out", str(tmp_path / "l"), "--no-progress")
    assert r.returncode == 2 and r.stderr.strip() == (f"error: {listed / 'train.txt'}: line 2: 'trainval/000000' is not "
                                                      "<split>/<scene>/<frame>"), r.stderr
