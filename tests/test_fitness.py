"""make fitness at tiny size: stopped in its lanes and resumed, every file it writes, its table, a run that only reads them, and the segmentation models alone."""
import json
import subprocess
import sys

import pytest
import torch
from PIL import Image

from conftest import FIXTURES, REPO

pytestmark = pytest.mark.heavy


def test_a_tiny_fitness_run_writes_its_table_plot_and_pictures_and_resumes(tmp_path, cache_dir):
    work, report = tmp_path / "work", tmp_path / "report"
    cmd = [sys.executable, str(REPO / "scripts" / "fitness.py"), "--tiny", "--work", str(work), "--report", str(report),
           "--no-progress"]
    first = [*cmd, "--sensor"]  # the frames also get the sensor's depth: one more model trained on it, one more score
    env = {**__import__("os").environ, "DATAGEN_CACHE": str(cache_dir)}
    # Ctrl-C once its training lanes run: the driver stops its lanes (SIGTERM), and the next run goes on
    report_file = tmp_path / "launch.json"
    launch = [sys.executable, str(REPO / "tests" / "launch.py"), str(report_file), "15", "--signal", "INT",
              "--after", str(work / "runs" / "n2" / "seg" / "*"), "--"]
    r = subprocess.run([*launch, *first], cwd=REPO, capture_output=True, text=True, env=env)
    stopped = json.loads(report_file.read_text())
    assert stopped["rc"] == 130 and not stopped["killed"], (stopped, r.stderr[-3000:])
    assert "stopped (exit 143); run the same command to go on" in r.stderr and "failed" not in r.stderr, r.stderr[-3000:]
    assert r.stderr.strip().splitlines()[-1] == "fitness: run stopped by SIGINT; run the same command to go on", \
        r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert not (work / "fitness.json").exists() and not list(work.glob("eval/*/metrics.json")), \
        "a lane went on after the stop"  # each lane stopped, whichever step the signal found it in
    # where the stopped run stands, from its files
    r = subprocess.run([*first, "--status"], cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.splitlines()
    assert lines[0].endswith(": 5 detectors of 3 steps in 2 lanes"), lines
    assert [x.split()[0] for x in lines[2:8]] == ["untrained", "n2", "n4", "n4-seed1", "n4-bg", "n4-sensor"], lines
    # dealt by their estimated seconds for the shortest longest lane (the largest size scores the real split
    # and the sensor's depth too, Ours-BG without a mask), so the lanes end together
    assert lines[8].startswith("lane 1 (n2, n4-seed1, n4-sensor): ") and lines[9].startswith("lane 2 (n4, n4-bg): "), \
        lines
    assert not (work / "fitness.json").exists()
    # the report of a stopped run: what is scored so far, no step run
    r = subprocess.run([*first, "--report-only"], cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    partial = (report / "FITNESS.md").read_text()
    assert "paper Table 1, Ours (reference only)" in partial and not (work / "fitness.json").exists()
    for pic in ("fitness.png", "fitness-predictions.jpg"):  # no trained model scored yet: neither is drawn or linked
        assert not (report / "images" / pic).exists() and pic not in partial
    r = subprocess.run(first, cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    table = json.loads((work / "fitness.json").read_text())
    assert list(table) == ["untrained", "n2", "n4", "n4-seed1", "n4-bg", "n4-sensor"]
    # --sensor: the largest exact-depth model also read with the sensor's depth, a model trained and scored on it
    assert [name for name, row in table.items() if "test_sensor" in row] == ["n4", "n4-sensor"]
    sensor = table["n4-sensor"]
    assert sensor["trained_depth"] == "sensor" and set(sensor) & {"test", "train", "val", "real"} == set()
    assert all("trained_depth" not in row for name, row in table.items() if name != "n4-sensor")
    for name, trained in (("n4", "exact"), ("n4-sensor", "sensor")):
        depth = table[name]["test_sensor"]["depth"]
        assert depth == {"source": "sensor", "trained": trained} and "part_map_agnostic" in table[name]["test_sensor"]
    assert "data.depth=sensor" in (work / "logs" / "train-n4-sensor.log").read_text()
    assert "data.depth=sensor" in (work / "logs" / "train-seg-n4-sensor.log").read_text()
    if FIXTURES.is_dir():  # the real-model split: 2 of the 20 fixtures at this size, a frame each, scored by the
        # largest masked size (the masked detector answers for real models; Ours-BG is not scored there)
        real = sorted((work / "lists" / "real.txt").read_text().split())
        assert len(real) == 2 and sorted((work / "real-models").iterdir())[0].name == sorted(FIXTURES.iterdir())[0].name
        assert [name for name, row in table.items() if "real" in row] == ["n4"]
        assert table["n4"]["real"]["frames"] == 2 and "part_map_agnostic" in table["n4"]["real"]
    # the untrained model and a second seed are there for the test split alone; no extra without --extra-bg
    scores = {"test", "test_bg", "train", "val", "real", "test_sensor"}
    assert all(set(table[n]) & scores == {"test"} for n in ("untrained", "n4-seed1")), table["n4-seed1"].keys()
    assert not any("test_bg" in row for row in table.values())
    for name, row in table.items():
        if name == "n4-sensor":
            continue
        for label in ("test",) if name in ("untrained", "n4-seed1") else ("test", "train"):
            assert {"part_map", "shape_map", "kinematics", "mask", "part_map_agnostic", "grouping",
                    "recall_raw"} <= set(row[label]), (name, label)
        if name == "n4-bg":  # the paper's Ours-BG: trained and tested without a mask
            assert row["test"]["mask"]["source"] == "none" and row["test"]["mask"]["trained"] == "none"
            continue
        assert row["test"]["mask"]["source"] == "predicted"
        if name != "untrained":
            assert row["train_seconds"] > 0 and 0 <= row["loader"]["data_share"] <= 1
    md = (report / "FITNESS.md").read_text()
    # the main table and its decomposition: the exact-depth models (4 rows each); the sensor's table: 3 rows
    assert md.count("\n| n") == 8 + 3 and "| untrained | 0 |" in md and "| n4-sensor | sensor | sensor |" in md
    assert "| n4 | exact | exact |" in md and "| n4 | exact | sensor |" in md and "Sensor depth (`--sensor`" in md and "paper Table 1, Ours (reference only)" in md
    assert "| n4-bg (Ours-BG: trained and tested without a mask) | 4 |" in md and "Where the test error is" in md
    assert "**Claim** (test part mAP@50 rises" in md and "**Targets** of the 4-frame run" in md
    assert md.count("(images/fitness-predictions.jpg)") == 1 and md.count("(images/fitness.png)") == 1
    for pic in ("fitness.png", "fitness-predictions.jpg"):
        with Image.open(report / "images" / pic) as im:
            assert im.width > 100 and im.height > 100
    # the real split: its generation and the largest masked model's score
    # the sensor run's two trainings and score, n4's score on the sensor's depth
    assert len(list((work / "logs").glob("*.log"))) == 18 + 4 + (2 if FIXTURES.is_dir() else 0)
    r = subprocess.run([*first, "--status"], cwd=REPO, capture_output=True, text=True, env=env)
    lines = r.stdout.splitlines()
    assert all(" 3 / 3 " in x and "test " in x and ("train " in x) == ("seed1" not in x) for x in lines[3:7]), lines
    assert " 3 / 3 " in lines[7] and "test_sensor " in lines[7] and "test_sensor " in lines[4], lines
    assert "test " in lines[2] and all(": 0 steps left" in x for x in lines[8:]), lines
    # the text around the table is kept; a second run skips every step and writes the same table
    (report / "FITNESS.md").write_text("# My notes\n\n" + md + "\nmore notes\n")
    r = subprocess.run(first, cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    again = (report / "FITNESS.md").read_text()
    assert again.startswith("# My notes") and again.endswith("more notes\n") and md.split("<!-- fitness table -->")[1] \
        .split("<!-- /fitness table -->")[0] in again
    assert json.loads((work / "fitness.json").read_text()) == table
    # another step budget, two seeds a size and a snapshot on the same frames: nothing generated, its own table and plots
    other = tmp_path / "other"
    longer_cmd = [*cmd[:4], str(other), *cmd[5:], "--data", str(work / "data"), "--steps", "4", "--own-frames", "1",
                  "--no-bg", "--seeds", "2", "--snapshots", "2"]
    r = subprocess.run(longer_cmd, cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    r = subprocess.run([*longer_cmd, "--status"], cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0 and all("test-2 " in x for x in r.stdout.splitlines()[3:7]), r.stdout
    assert not (other / "data").exists() and not (other / "logs" / "generate.log").exists()
    longer = json.loads((other / "fitness.json").read_text())
    assert list(longer) == ["untrained", "n2", "n2-seed1", "n4", "n4-seed1"]
    assert [row.get("steps") for row in longer.values()] == [None, 4, 4, 4, 4]
    assert all(row["train"]["frames"] == 1 for name, row in longer.items() if name in ("n2", "n4"))
    assert not any("train" in row or "test_bg" in row for name, row in longer.items() if name not in ("n2", "n4"))
    assert "curve" not in longer["untrained"] and all(
        {"part_map", "shape_map"} <= set(row["curve"]["2"]) for name, row in longer.items() if name != "untrained")
    assert all(torch.load(other / "runs" / name / "checkpoint-2.pt", weights_only=True)["step"] == 2
               for name in longer if name != "untrained")
    # the curve first: a lane's runs (n2 then n4) are all trained to the snapshot and scored there before any goes on
    for first, then in (("n2", "n4"), ("n2-seed1", "n4-seed1")):
        snapshot_scored = (other / "eval" / f"{then}-test-2" / "metrics.json").stat().st_mtime
        assert snapshot_scored < (other / "runs" / first / "checkpoint.pt").stat().st_mtime, (first, then)
        log = (other / "logs" / f"train-{first}.log").read_text()
        assert "train.pause_at=2" in log and "trained 2 steps of 4 (train.pause_at" in log, log[-2000:]
    both = (report / "FITNESS.md").read_text()
    assert both.startswith(again.rstrip()) and "## Trained for 4 detector steps" in both
    assert both.count("<!-- fitness table-4steps -->") == 1 and "| detector steps |" in both
    assert (report / "images" / "fitness-4steps.png").exists() and (report / "images" / "fitness-4steps-predictions.jpg").exists()
    assert "| model | training frames | 2 steps | 4 steps |" in both and "\nAt 2 steps: **Claim**" in both
    assert "(images/fitness-4steps-curve.png)" in both and (report / "images" / "fitness-4steps-curve.png").exists()
    # the segmentation models alone, two seeds a size, on the same frames: their masks scored, their own table and plot
    seg = tmp_path / "seg"
    seg_cmd = [*cmd[:4], str(seg), *cmd[5:], "--data", str(work / "data"), "--segment-only", "--seeds", "2"]
    r = subprocess.run(seg_cmd, cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    masks = json.loads((seg / "fitness-segment.json").read_text())
    assert list(masks) == ["untrained", "n2", "n2-seed1", "n4", "n4-seed1"]
    for name, row in masks.items():
        assert row["seg_test"]["mask"]["source"] == "predicted" and 0 <= row["seg_test"]["mask"]["iou"] <= 1, name
        assert "shape_map" not in row["seg_test"], name  # eval --mask-only: a segmentation model's masks alone
        assert not FIXTURES.is_dir() or 0 <= row["seg_real"]["mask"]["iou"] <= 1, name
        assert row["seg_train"]["frames"] == 2 and not (seg / "runs" / name / "checkpoint.pt").exists()
    assert not (seg / "data").exists() and all((seg / "runs" / n / "seg" / "checkpoint.pt").exists() for n in masks)
    final = (report / "FITNESS.md").read_text()
    assert final.startswith(both.rstrip()) and "## The segmentation model alone" in final
    assert final.count("<!-- fitness segment table -->") == 1 and "| n4-seed1 | 4 | " in final
    assert "**Claim** (test mask IoU rises" in final and "(images/fitness-segment.png)" in final
    with Image.open(report / "images" / "fitness-segment.png") as im:
        assert im.width > 100 and im.height > 100
    r = subprocess.run([*seg_cmd, "--status"], cwd=REPO, capture_output=True, text=True, env=env)
    lines = r.stdout.splitlines()
    assert lines[0].endswith(": 4 segmentation models of 3 steps in 2 lanes") and "mask IoU" in lines[1], lines
    assert all(" 3 / 3 " in x and "seg_test " in x for x in lines[3:7]), lines
    r = subprocess.run([*seg_cmd, "--snapshots", "2"], cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 2 and r.stderr.strip() == ("fitness: --snapshots, --no-bg and --sensor are the detector's; "
                                                      "--segment-only trains none"), r.stderr
    # another segmentation budget (one seed a size, the largest's second seed still there): its own table and plot
    seg4 = [*cmd[:4], str(tmp_path / "seg4"), *cmd[5:], "--data", str(work / "data"), "--segment-only", "--seeds", "1",
            "--steps", "4"]
    r = subprocess.run(seg4, cwd=REPO, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert [row.get("steps") for row in json.loads((tmp_path / "seg4" / "fitness-segment.json").read_text()).values()] \
        == [None, 4, 4, 4]
    four = (report / "FITNESS.md").read_text()
    assert four.startswith(final.rstrip()) and "## The segmentation model alone, 4 steps" in four
    assert four.count("<!-- fitness segment table-4steps -->") == 1 and "(images/fitness-segment-4steps.png)" in four
    assert (report / "images" / "fitness-segment-4steps.png").exists()
