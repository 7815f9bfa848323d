"""The paper's test protocol: mask sources, the segmentation model, OPD's kinematic rule, Table 3's
precision and baseline, data-parallel training, and inputs that cannot crash the consumer or run code."""
import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import REPO  # noqa: E402

TINY = REPO / "configs" / "model" / "cpu-tiny.yaml"


def refmodel(*args, **kw):
    return subprocess.run([sys.executable, "-m", "refmodel", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, **kw)


def one_line(r, *needles):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1 and "Traceback" not in r.stderr, lines[-5:]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


# --- pure pieces -----------------------------------------------------------------------------

def _pair(pred_type, gt_type, state=(0.5, 0.4), axis=((0, 1, 0), (0, 1, 0)), origin=((0, 0, 0), (0, 0, 0.1))):
    return ({"type": pred_type, "state": state[0], "axis": np.array(axis[0], float), "origin": np.array(origin[0], float)},
            {"type": gt_type, "state": state[1], "axis": np.array(axis[1], float), "origin": np.array(origin[1], float)})


def test_a_prismatic_prediction_on_a_revolute_part_counts_in_type_accuracy_not_in_the_state_error():
    from refmodel.metrics import kinematic_errors

    right = _pair(1, 1, state=(0.5, 0.4))  # revolute on revolute: 0.1 rad state error, MD 10 cm
    wrong = _pair(2, 1, state=(0.0, 2.0), axis=((1, 0, 0), (0, 1, 0)))  # prismatic on revolute
    base = _pair(0, 0)
    k = kinematic_errors([right, wrong, base])
    assert k["type_accuracy"] == pytest.approx(2 / 3)  # every matched part, the base too
    assert k["parts"] == 2 and k["scored"] == 1
    assert k["state_revolute_deg"] == pytest.approx(np.degrees(0.1))  # the wrong type's 2 rad left out
    assert k["oe_deg"] == pytest.approx(0.0) and k["md_cm"] == pytest.approx(10.0)
    assert np.isnan(k["state_prismatic_cm"])  # no prismatic ground truth: nothing to compare
    k = kinematic_errors([wrong])
    assert k["type_accuracy"] == 0 and np.isnan(k["state_revolute_deg"]) and np.isnan(k["oe_deg"])


def test_precision_is_true_positives_over_all_predictions():
    from datagen.io import box_corners
    from refmodel.metrics import mean_corner_distance, per_category_ap

    R, s = np.eye(3), np.ones(3)
    gt = {0: [{"frame": 0, "category": "box", "ignore": False, "size": s, "corners": box_corners(np.zeros(3), R, s)}]}
    preds = [{"frame": 0, "category": "box", "score": 0.9, "corners": box_corners(np.zeros(3), R, s)},
             {"frame": 0, "category": "box", "score": 0.8, "corners": box_corners(np.zeros(3), R, s)},  # duplicate
             {"frame": 0, "category": "box", "score": 0.7, "corners": box_corners(np.full(3, 5.0), R, s)}]
    aps, mean, pairs, precision = per_category_ap(preds, gt, ["box"], mean_corner_distance, 0.5, False)
    assert mean == 1.0 and len(pairs) == 1 and precision == pytest.approx(1 / 3)


# --- models and data used below -----------------------------------------------------------------

@pytest.fixture(scope="module")
def seg_run(tiny_dataset, tmp_path_factory):
    """cpu-tiny's segmentation model memorizing the tiny dataset's 4 trainval frames (full size,
    no flips, no depth noise: memorizing is what is measured)."""
    run = tmp_path_factory.mktemp("seg")
    r = refmodel("train-seg", "--config", TINY, "--data", tiny_dataset, "--out", run, "--no-progress",
                 "segment.train.split=trainval", "segment.train.frames=4", "segment.train.max_steps=150",
                 "segment.train.lr=3e-3", "segment.train.log_every=50", "segment.image_scale=1", "segment.flip=false",
                 "data.augment.depth_noise=false")
    assert r.returncode == 0, r.stderr[-3000:]
    return run


@pytest.fixture(scope="module")
def one_step_run(tiny_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("one-step")
    r = refmodel("train", "--config", TINY, "--data", tiny_dataset, "--out", run, "--no-progress",
                 "train.max_steps=1", "train.split=trainval")
    assert r.returncode == 0, r.stderr[-3000:]
    return run


@pytest.fixture(scope="module")
def oracle(tiny_dataset, tmp_path_factory):
    pred = tmp_path_factory.mktemp("oracle") / "pred"
    r = refmodel("predict", "--oracle", "--data", tiny_dataset, "--split", "test", "--out", pred, "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    return pred


# --- mask sources through predict and eval -------------------------------------------------------

@pytest.mark.heavy
def test_the_segmentation_model_overfits_four_frames_and_the_oracle_scores_100_with_every_mask(
        tiny_dataset, seg_run, tmp_path):
    log = [json.loads(x) for x in (seg_run / "log.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == 150 and log[-1]["total"] < 0.5 * log[0]["total"]
    for source in ("gt", "none", "predicted"):
        pred = tmp_path / f"oracle-{source}"
        r = refmodel("predict", "--oracle", "--mask", source, "--seg-checkpoint", seg_run / "checkpoint.pt",
                     "--data", tiny_dataset, "--split", "trainval", "--frames", "4", "--out", pred, "--no-progress")
        assert r.returncode == 0, r.stderr[-2000:]
        r = refmodel("eval", "--data", tiny_dataset, "--pred", pred, "--split", "trainval", "--frames", "4",
                     "--out", tmp_path / f"eval-{source}")
        assert r.returncode == 0, r.stderr[-2000:]
        m = json.loads((tmp_path / f"eval-{source}" / "metrics.json").read_text())
        assert set(m["part_map"].values()) == {1.0} and set(m["shape_map"].values()) == {1.0}, source
        assert m["mask"]["source"] == source and f"Input mask: **{source}**" in r.stdout
        if source == "gt":
            assert "upper bound (GT mask)" in r.stdout
        if source == "none":
            assert m["mask"]["recall"] == 1.0 and "Ours-BG" in r.stdout
        if source == "predicted":
            assert m["mask"]["iou"] >= 0.9, m["mask"]  # the segmentation model memorized its 4 frames
            # the mask alone (the fitness run's segmentation scores): the same figures, nothing else scored
            r = refmodel("eval", "--data", tiny_dataset, "--pred", pred, "--split", "trainval", "--frames", "4",
                         "--out", tmp_path / "mask-only", "--mask-only")
            only = json.loads((tmp_path / "mask-only" / "metrics.json").read_text())
            assert r.returncode == 0 and only["mask"] == m["mask"] and only["frames"] == 4, r.stderr[-2000:]
            assert not {"shape_map", "part_map", "kinematics"} & set(only) and "Shape mAP" not in r.stdout
            next(pred.rglob("mask.png")).unlink()
            r = refmodel("eval", "--data", tiny_dataset, "--pred", pred, "--split", "trainval", "--frames", "4",
                         "--out", tmp_path / "no-mask", "--mask-only")
            assert r.returncode == 2 and r.stderr.strip() == f"error: {pred}: a frame without mask.png, --mask-only " \
                                                              "has no mask to score", r.stderr[-2000:]
            assert not (tmp_path / "no-mask").exists()


@pytest.mark.heavy
def test_a_trained_model_predicts_and_is_scored_with_each_mask_source(tiny_dataset, one_step_run, seg_run, tmp_path):
    ckpt = one_step_run / "checkpoint.pt"
    shutil.copytree(seg_run, one_step_run / "seg", dirs_exist_ok=True)  # the default --seg-checkpoint place
    for source in ("predicted", "none", "gt"):
        pred = tmp_path / source
        r = refmodel("predict", "--checkpoint", ckpt, "--mask", source, "--data", tiny_dataset, "--out", pred,
                     "--no-progress", "infer.runs=1")
        assert r.returncode == 0 and f"mask {source}" in r.stdout, r.stderr[-2000:]
        mask = next(pred.rglob("mask.png"))
        assert json.loads((mask.parent / "prediction.json").read_text())["mask"] == source
        r = refmodel("eval", "--data", tiny_dataset, "--pred", pred, "--out", tmp_path / f"eval-{source}")
        assert r.returncode == 0, r.stderr[-2000:]
        m = json.loads((tmp_path / f"eval-{source}" / "metrics.json").read_text())
        assert m["mask"]["source"] == source and 0 <= m["mask"]["iou"] <= 1
        assert "part_precision" in m and "type_accuracy" in m["kinematics"]
        assert "mAP@t: a predicted part matches" in r.stdout  # the rule under the table's header
    r = refmodel("predict", "--checkpoint", ckpt, "--mask", "predicted", "--seg-checkpoint", tmp_path / "nope.pt",
                 "--data", tiny_dataset, "--out", tmp_path / "x", "--no-progress")
    one_line(r, "--seg-checkpoint")


@pytest.mark.heavy
def test_no_fusion_runs_the_training_number_of_queries(tiny_dataset, one_step_run, tmp_path):
    """The paper's "w/o QO, PF, kIoU" baseline: N_q = 128 (cpu-tiny: 32) at test, not 512 (64)."""
    pred = tmp_path / "pred"
    r = refmodel("predict", "--checkpoint", one_step_run / "checkpoint.pt", "--mask", "gt", "--no-fusion", "--data",
                 tiny_dataset, "--frames", "1", "--out", pred, "--no-progress", "infer.objectness_threshold=0",
                 "infer.iou_threshold=1", "infer.mesh_resolution=8")
    assert r.returncode == 0, r.stderr[-2000:]
    parts = json.loads(next(pred.rglob("prediction.json")).read_text())["parts"]
    assert len(parts) == 32  # every query of one run survives a threshold of 0 and an NMS at IoU 1


# --- data parallelism and accumulation ------------------------------------------------------------

@pytest.mark.heavy
def test_two_gloo_processes_and_accumulation_give_the_gradients_of_one_batch(tiny_dataset, tmp_path):
    r = subprocess.run([sys.executable, str(REPO / "tests" / "ddp_check.py"), str(tiny_dataset), str(tmp_path)],
                       cwd=REPO, capture_output=True, text=True, env={**__import__("os").environ, "DDP_PORT": "29611"})
    assert r.returncode == 0, r.stderr[-3000:]

    def rel(a, b):
        return float(sum((a[k] - b[k]).norm() ** 2 for k in a) ** 0.5 / sum(a[k].norm() ** 2 for k in a) ** 0.5)

    g = {n: torch.load(tmp_path / f"{n}.pt", weights_only=True) for n in ("single", "ddp", "single-eval", "accumulated")}
    assert g["single"].keys() == g["ddp"].keys() and len(g["single"]) > 300
    assert rel(g["single"], g["ddp"]) < 1e-6  # 2 processes x 2 frames = 1 process x 4 frames
    assert rel(g["single-eval"], g["accumulated"]) < 1e-9  # 2 micro-batches of 2 = 1 batch of 4
    assert rel(g["single"], g["single-eval"]) > 0.01  # batch norm's statistics matter: the test can fail


def torchrun(args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    """``torchrun --standalone --nproc-per-node 2 ARGS``. One that does not end in ``timeout`` fails
    the test with every rank's Python stacks (faulthandler, on SIGABRT), so a hang shows where it is."""
    import os
    import signal

    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", *args]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONFAULTHANDLER": "1"})
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                pid, ppid = int(stat.parent.name), int(stat.read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError):
                continue
            if ppid == proc.pid:
                os.kill(pid, signal.SIGABRT)  # the rank's faulthandler writes its stacks to the shared stderr
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        pytest.fail(f"torchrun did not end in {timeout:.0f} s; its output and the ranks' stacks:\n{out[-2000:]}\n{err[-8000:]}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


@pytest.mark.heavy
def test_torchrun_trains_two_processes_with_one_checkpoint_and_log(tiny_dataset, tmp_path):
    common = ["--config", TINY, "--data", tiny_dataset, "--no-progress", "train.split=trainval", "train.max_steps=2",
              "train.log_every=1", "model.enc_dropout=0", "model.dec_dropout=0", "model.mlp_dropout=0",
              "data.points=512", "data.shape_points=512"]
    r = torchrun(["-m", "refmodel", "train", "--out", str(tmp_path / "two"), "train.batch=2", *map(str, common)])
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.count("trained 2 steps") == 1  # the first process speaks for both
    r = refmodel("train", "--out", tmp_path / "one", "train.batch=4", *common)
    assert r.returncode == 0, r.stderr[-3000:]
    logs = {n: [json.loads(x) for x in (tmp_path / n / "log.jsonl").read_text().splitlines()] for n in ("one", "two")}
    assert [e["step"] for e in logs["two"]] == [1, 2]  # one log, written once
    for a, b in zip(logs["one"], logs["two"]):
        assert a["total"] == pytest.approx(b["total"], rel=1e-4)  # each step saw the same frames
    one, two = (torch.load(tmp_path / n / "checkpoint.pt", weights_only=True) for n in ("one", "two"))
    assert two["step"] == 2 and max(float((one["model"][k].float() - two["model"][k].float()).abs().max())
                                    for k in one["model"]) < 5e-3  # two Adam steps of lr <= 9e-4 apart at most


# --- inputs that cannot crash it or run code -------------------------------------------------------

def _first_prediction(pred):
    f = sorted(pred.rglob("prediction.json"))[0]
    return f, json.loads(f.read_text())


def _articulated(d):
    return next(k for k, p in enumerate(d["parts"]) if p["joint"]["type"] != "fixed")


BAD_PREDICTIONS = {
    "truncated": (lambda f, d: f.write_text(json.dumps(d)[: len(json.dumps(d)) // 2]), ["not valid JSON", "truncated"]),
    "format": (lambda f, d: f.write_text(json.dumps({**d, "format": "refmodel-prediction/9"})),
               ["format is \"refmodel-prediction/9\""]),
    "missing mesh": (lambda f, d: (f.parent / d["parts"][0]["mesh"]).unlink(), ["part 0: mesh names", "missing"]),
    "non-finite": (lambda f, d: (d["parts"][0]["box"]["center"].__setitem__(0, float("nan")), f.write_text(json.dumps(d))),
                   ["part 0: box.center holds a non-finite number"]),
    "negative size": (lambda f, d: (d["parts"][0]["box"]["size"].__setitem__(1, -0.2), f.write_text(json.dumps(d))),
                      ["part 0: box.size", "positive"]),
    "zero axis": (lambda f, d: (d["parts"][_articulated(d)]["joint"].__setitem__("axis", [0, 0, 0]),
                                f.write_text(json.dumps(d))), ["joint.axis", "non-zero length"]),
    "not a rotation": (lambda f, d: (d["parts"][0]["box"].__setitem__("rotation", [[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
                                     f.write_text(json.dumps(d))), ["part 0: box.rotation is not a proper rotation"]),
    "score": (lambda f, d: (d["parts"][0].__setitem__("score", -0.5), f.write_text(json.dumps(d))),
              ["part 0: score is -0.5, negative"]),
    "another frame's": (lambda f, d: f.write_text(json.dumps({**d, "frame": "test/000099/00"})),
                        ['frame is "test/000099/00", but the file is in test/', "folder"]),
    "another dataset's": (lambda f, d: f.write_text(json.dumps({**d, "dataset": "0123456789abcdef"})),
                          ["predicted from another dataset (config hash 0123456789abcdef, this one's"]),
    "mixed categories": (lambda f, d: (_rename_second_part_of_first_instance(d), f.write_text(json.dumps(d))),
                         ["category is", "where part 0 of the same instance", "(an instance has one)"]),
}


def _rename_second_part_of_first_instance(d):
    k = [j for j, p in enumerate(d["parts"]) if p["instance"] == d["parts"][0]["instance"]][1]
    d["parts"][k]["category"] = next(c for c in ("oven", "table") if c != d["parts"][0]["category"])


@pytest.mark.heavy
@pytest.mark.parametrize("case", list(BAD_PREDICTIONS))
def test_a_bad_prediction_file_is_one_line_naming_file_part_and_key(case, tiny_dataset, oracle, tmp_path):
    pred = tmp_path / "pred"
    shutil.copytree(oracle, pred)
    f, d = _first_prediction(pred)
    spoil, needles = BAD_PREDICTIONS[case]
    spoil(f, d)
    r = refmodel("eval", "--data", tiny_dataset, "--pred", pred, "--out", tmp_path / "out")
    one_line(r, str(f) if case != "missing mesh" else str(f.parent), *needles)
    assert not (tmp_path / "out").exists()  # nothing half-written


@pytest.mark.heavy
def test_predict_refuses_to_write_into_a_dataset(tiny_dataset, tmp_path):
    """Predictions mirror the frame folders: into the dataset, they landed among its own files."""
    other = tmp_path / "other"
    other.mkdir()
    (other / "dataset.json").write_text("{}")
    for out in (tiny_dataset, other):
        r = refmodel("predict", "--oracle", "--data", tiny_dataset, "--split", "test", "--frames", "1", "--out", out)
        one_line(r, f"--out {out}: a dataset's folder", "a folder of their own")
    assert not list(tiny_dataset.rglob("prediction.json")) and sorted(p.name for p in other.iterdir()) == ["dataset.json"]


@pytest.mark.heavy
def test_eval_refuses_the_frames_of_two_predict_runs(tiny_dataset, oracle, tmp_path):
    """A folder predicted again with other settings (or another checkpoint) and fewer frames held
    frames of both runs, scored as one; the same run again writes the same files."""
    pred = tmp_path / "pred"
    shutil.copytree(oracle, pred)
    first, _ = _first_prediction(pred)
    before = first.read_bytes()
    args = ("predict", "--oracle", "--data", tiny_dataset, "--split", "test", "--frames", "1", "--out", pred,
            "--no-progress")
    r = refmodel(*args)
    assert r.returncode == 0 and first.read_bytes() == before, r.stderr[-2000:]
    r = refmodel(*args, "infer.runs=2")
    assert r.returncode == 0, r.stderr[-2000:]
    r = refmodel("eval", "--data", tiny_dataset, "--pred", pred, "--out", tmp_path / "out")
    one_line(r, f"{pred}: frames of two predict runs (predicted_by", "predict the split into a folder of its own")
    assert not (tmp_path / "out").exists()


@pytest.mark.heavy
def test_scores_above_one_rank_as_confidences(tiny_dataset, oracle, tmp_path):
    """Part fusion scores a part found in more runs than N_Q above 1 (the paper's KPF); eval ranks by
    it: every true part at 1.5 and a false one (a true one 1 m off) at 2 puts a false positive first,
    the same false part at 0.5 leaves every mAP at 100."""
    scores = {}
    for name, false_score in (("first", 2.0), ("last", 0.5)):
        pred = tmp_path / name
        shutil.copytree(oracle, pred)
        for f in sorted(pred.rglob("prediction.json")):
            d = json.loads(f.read_text())
            for p in d["parts"]:
                p["score"] = 1.5
            if f == sorted(pred.rglob("prediction.json"))[0]:
                off = json.loads(json.dumps(d["parts"][0]))
                off["box"]["center"][0] += 1.0
                d["parts"].append({**off, "score": false_score})
            f.write_text(json.dumps(d))
        r = refmodel("eval", "--data", tiny_dataset, "--pred", pred, "--split", "test", "--out", tmp_path / f"e-{name}")
        assert r.returncode == 0, r.stderr[-2000:]
        scores[name] = json.loads((tmp_path / f"e-{name}" / "metrics.json").read_text())["part_map"]["@50"]
    assert scores["last"] == pytest.approx(1.0) and scores["first"] < 0.99, scores


class _Planted:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (__import__("os").system, (f"touch {self.marker}",))


@pytest.mark.heavy
@pytest.mark.parametrize("case", ["planted pickle", "corrupted", "truncated", "text", "not a checkpoint",
                                  "a segmentation model's"])
def test_a_bad_checkpoint_is_one_line_and_never_runs_code(case, tiny_dataset, one_step_run, tmp_path):
    bad, marker = tmp_path / "bad.pt", tmp_path / "code-ran"
    good = (one_step_run / "checkpoint.pt").read_bytes()
    if case == "planted pickle":
        state = torch.load(one_step_run / "checkpoint.pt", weights_only=True)
        state["config"] = _Planted(marker)
        torch.save(state, bad, pickle_protocol=pickle.DEFAULT_PROTOCOL)
        needle = "refused"
    elif case == "corrupted":
        bad.write_bytes(good[:-3000] + bytes(range(256)) * 10 + good[-440:])  # the zip's directory overwritten
        needle = "truncated or not a checkpoint"
    elif case == "truncated":
        bad.write_bytes(good[: len(good) // 2])
        needle = "truncated or not a checkpoint"
    elif case == "text":  # read as pickle opcodes, it was refused as "could run code"
        bad.write_text("x\n")
        needle = "truncated or not a checkpoint (not the zip archive torch.save writes)"
    elif case == "a segmentation model's":  # train-seg's weights under --checkpoint: a missing-keys dump
        state = torch.load(one_step_run / "checkpoint.pt", weights_only=True)
        torch.save({**state, "model": {"aspp.0.branches.0.0.weight": torch.zeros(8, 8, 1, 1)}}, bad)
        needle = "not a detector's (none of its weights is one; refmodel train writes a detector's checkpoint"
    else:
        torch.save({"weights": torch.zeros(3)}, bad)
        needle = "not a refmodel checkpoint"
    r = refmodel("predict", "--checkpoint", bad, "--mask", "gt", "--data", tiny_dataset, "--out", tmp_path / "p",
                 "--no-progress")
    one_line(r, f"checkpoint {bad}", needle)
    assert not marker.exists() and not (tmp_path / "p").exists()


@pytest.mark.heavy
def test_resuming_with_another_model_is_one_line(tiny_dataset, one_step_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(one_step_run, run)
    r = refmodel("train", "--config", TINY, "--data", tiny_dataset, "--out", run, "--resume", "--no-progress",
                 "train.split=trainval", "train.max_steps=2", "model.enc_dim=32")
    one_line(r, "holds another model", "model.enc_dim: 64 in the checkpoint, 32 given")


@pytest.mark.heavy
def test_a_dataset_without_occupancy_samples_or_without_the_split_is_one_line(tiny_dataset, oracle, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(tiny_dataset, bare)
    for f in bare.rglob("occupancy.npz"):
        f.unlink()
    r = refmodel("train", "--config", TINY, "--data", bare, "--out", tmp_path / "o", "--no-progress")
    one_line(r, "no occupancy samples")
    shutil.rmtree(bare / "test")
    r = refmodel("predict", "--oracle", "--data", bare, "--split", "test", "--out", tmp_path / "p", "--no-progress")
    one_line(r, "split 'test' has no frames")
    r = refmodel("eval", "--data", bare, "--pred", oracle, "--split", "test", "--out", tmp_path / "e")
    one_line(r, "split 'test' has no frames")
