"""Every benchmark section runs once at tiny size, so an entry point cannot break unseen.
The figures they print are not checked: speed is measured by `make bench`, not by tests."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.heavy


def _bench(*args, env=None):
    return subprocess.run([sys.executable, "-m", "benchmarks", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=1200, env=env)


def test_every_generator_section_runs_at_tiny_size(cache_dir, tmp_path):
    tmp = tmp_path / "tmp"  # the benchmarks' system temp folder, empty again at the end
    tmp.mkdir()
    r = _bench("--tiny", "--cache", cache_dir, "--json", tmp_path / "figures.json",
               env={**os.environ, "TMPDIR": str(tmp)})
    assert r.returncode == 0, r.stderr[-3000:]
    assert not list(tmp.iterdir()), sorted(p.name for p in tmp.iterdir())
    for section in ("[scene]", "[render]", "[memory]", "[shapes]", "[scale]", "[quality] frame 2/2"):
        assert section in r.stdout, (section, r.stdout[-2000:])
    assert "PSNR per frame" in r.stdout
    assert "ray" in r.stdout.split("[scale] executor", 1)[1]
    assert (tmp_path / "figures.json").stat().st_size > 0


def test_the_quality_section_scores_only_the_frames_of_the_chosen_models(cache_dir, tmp_path):
    r = _bench("quality", "--tiny", "--cache", cache_dir, "--quality-sources", "procedural", "--reference-noise",
               "--quality-table", tmp_path / "table.md")
    assert r.returncode == 0, r.stderr[-3000:]
    frames = next(line for line in r.stdout.splitlines() if line.startswith("[quality] 2 frames"))
    assert "procedural trainval 0" in frames and "partnet" not in frames, frames
    assert "the references' own PSNR against the converged image" in r.stdout
    assert r.stdout.count("; against the converged image ") == 2  # both settings of the tiny grid
    assert "PSNR worst vs converged" in (tmp_path / "table.md").read_text()


def test_the_model_section_runs_at_tiny_size(tiny_dataset):
    r = _bench("model", "--configs", "cpu-tiny", "--batches", "1", "--steps", "1", "--data", tiny_dataset,
               "--frames", "1", "--profile", "cpu-tiny", "--profile-batch", "1", "--loader-config", "cpu-tiny",
               "--loader-steps", "3")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "s/step" in r.stdout and "predict with QO + PF" in r.stdout and "eval:" in r.stdout
    stages = next(line for line in r.stdout.splitlines() if "by stage" in line)
    for stage in ("fps", "ball query", "encoder attention", "matcher", "shape decoder", "backward"):
        assert f"{stage} " in stages and f"{stage} not seen" not in stages, stage  # every stage in the profile
    assert "data share" in r.stdout
    # the part grid in predict's chunks gives the logits the large chunks give, to the bit
    assert "cpu-tiny part mesh grid (32768 points)" in r.stdout and "logits the same bits" in r.stdout


def test_an_unknown_section_is_one_clear_error():
    r = _bench("rendr")
    assert r.returncode == 2 and "unknown section 'rendr'" in r.stderr
    assert "or a command: model, learning," in r.stderr and "naming" in r.stderr  # not the generator's sections alone
    r = _bench("scene", "--json", REPO)  # a folder for the figures' file: refused before the sections run
    assert r.returncode == 2 and f"--json {REPO}: a folder" in r.stderr and "figures" not in r.stdout


def test_an_unknown_model_config_or_a_count_below_1_is_one_clear_error():
    r = _bench("model", "--configs", "cpu-tiny", "cpu-smal")  # a ConfigError traceback before
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].endswith(
        "error: no model config 'cpu-smal' (configs/model/cpu-smal.yaml); choose from cpu-small, cpu-tiny, gpu, paper")
    r = _bench("scene", "--scenes", "0")  # a ZeroDivisionError traceback before
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].endswith(
        "error: argument --scenes: '0': expected an integer of at least 1"), r.stderr[-2000:]


def test_the_learning_section_trains_both_settings_and_prints_the_ratio(tiny_dataset, tmp_path):
    r = _bench("learning", "--data", tiny_dataset, "--config", "cpu-tiny", "--frames", "4", "--log-every", "1",
               "--window", "1", "--baseline", "train.max_steps=3 data.workers=0",
               "--candidate", "train.max_steps=3 data.workers=0 train.lr=2e-3 train.warmup_steps=1",
               "--out", tmp_path / "runs")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "[learning] baseline: 3 steps" in r.stdout and "[learning] candidate: 3 steps" in r.stdout, r.stdout
    assert "reaches it at step" in r.stdout.split("[learning] baseline:", 1)[1].splitlines()[0]  # its own final loss
    for run in ("baseline", "candidate"):
        assert len((tmp_path / "runs" / run / "log.jsonl").read_text().splitlines()) == 3


def _tiny_detector(data, tmp_path) -> Path:
    """A cpu-tiny detector trained 2 steps on 2 frames: the run folder."""
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "refmodel", "train", "--config", str(REPO / "configs/model/cpu-tiny.yaml"),
                        "--data", str(data), "--out", str(run), "--no-progress", "train.frames=2",
                        "train.max_steps=2", "data.workers=0"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    return run


def test_the_boxes_section_takes_a_detectors_box_error_apart(tiny_dataset, tmp_path):
    run = _tiny_detector(tiny_dataset, tmp_path)
    r = _bench("boxes", "--checkpoint", run / "checkpoint.pt", "--data", tiny_dataset, "--split", "trainval",
               "--frames", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    for row in ("corners in order", "up to the box's symmetries", "centre alone", "rotation error", "recall @50",
                "scenes drawn with replacement",
                "raw queries across a frame (std)", "objectness of the raw queries", "category of the raw query",
                "fronts about the part's up axis", "grouping"):
        assert row in r.stdout, (row, r.stdout)
    from collections import Counter

    from datagen.io import Dataset

    ds = Dataset(tiny_dataset)  # naming's baseline, from the frames' own labels
    named = [ins.category for ref in ds.frames("trainval")[:2] for f in [ds.load(ref)] for p in f.parts
             for ins in f.instances if ins.id == p.instance and not ins.ignored]
    share = round(100 * max(Counter(named).values()) / len(named))
    assert f"the commonest category alone: {share}%" in r.stdout, (share, r.stdout)
    bad = _bench("boxes", "--checkpoint", tmp_path / "none.pt", "--data", tiny_dataset)
    assert bad.returncode == 2 and len(bad.stdout.strip().splitlines()) == 1 and "none.pt" in bad.stdout
    one = _bench("boxes", "--checkpoint", run / "checkpoint.pt", "--data", tiny_dataset, "--split", "trainval",
                 "--frames", "1", "--draws", "0", "infer.runs=1", "infer.queries=8")  # inference settings tried
    assert one.returncode == 0 and "infer.runs=1, infer.queries=8" in one.stdout, one.stderr[-3000:]  # untrained
    assert "drawn with replacement" not in one.stdout  # --draws 0: no sampling error
    bad = _bench("boxes", "--checkpoint", run / "checkpoint.pt", "--data", tiny_dataset, "infer.runs=0")
    assert bad.returncode == 2 and len(bad.stdout.strip().splitlines()) == 1 and "infer.runs" in bad.stdout


def test_the_scene_bootstrap_draws_whole_scenes_with_replacement():
    from benchmarks.boxes import scene_bootstrap
    from datagen.io import box_corners

    def part(frame, x):
        c, R, s = np.array([x, 0.0, 2.0]), np.eye(3), np.array([0.4, 0.4, 0.4])
        return {"frame": frame, "category": "box", "ignore": False, "center": c, "rotation": R, "size": s,
                "corners": box_corners(c, R, s), "score": 0.9}

    # scene a: two frames, every part found; scene b: one frame, its part missed
    gts = {"test/a/00": [part("test/a/00", 0.0)], "test/a/01": [part("test/a/01", 1.0)], "test/b/00": [part("test/b/00", 0.0)]}
    preds = [part("test/a/00", 0.0), part("test/a/01", 1.0)]
    from refmodel.metrics import agnostic_ap, mean_corner_distance

    both = agnostic_ap(preds, gts, mean_corner_distance, 0.5, False)[0]  # a and b once each: 2 of 3 parts
    draws = scene_bootstrap(preds, gts, draws=200)
    assert 0 < both < 1 and set(np.round(draws, 9)) == {0.0, 1.0, round(both, 9)}  # aa, bb, ab: whole scenes
    assert 0.15 < np.mean(draws == 1.0) < 0.35  # aa: a quarter of the draws


def test_the_grouping_line_tells_spread_embeddings_from_collapsed_ones():
    from benchmarks.boxes import grouping_lines
    from datagen.io import box_corners

    def part(x, instance, embed):
        c, R, s = np.array([x, 0.0, 2.0]), np.eye(3), np.array([0.4, 0.4, 0.4])
        return {"frame": "test/a/00", "category": "box", "ignore": False, "center": c, "rotation": R, "size": s,
                "corners": box_corners(c, R, s), "score": 0.9, "instance": instance, "embed": np.array(embed)}

    # two true instances of two parts each, every box perfect
    gts = {"test/a/00": [part(x, 1 + (x > 1), [0.0]) for x in (0.0, 0.5, 2.0, 2.5)]}
    spread = [part(x, 1 + (x > 1), [3.0 * (x > 1) + 0.1 * (x % 1 > 0)]) for x in (0.0, 0.5, 2.0, 2.5)]
    line, = grouping_lines(spread, gts)
    assert "adjusted Rand index 1.00 over 1 frames, 2.00 instances a frame for 2.00" in line, line
    assert "a median 0.100 (2 pairs) apart in one true instance, 3.000 (4 pairs) in two" in line, line
    collapsed = [dict(p, instance=1, embed=np.array([0.001 * k])) for k, p in enumerate(spread)]
    line, = grouping_lines(collapsed, gts)
    assert "adjusted Rand index 0.00 over 1 frames, 1.00 instances a frame for 2.00" in line, line
    assert grouping_lines(spread[:1], gts) == ["grouping: no frame has two parts matched at @50"]


def test_the_naming_section_names_object_pixels_beside_the_commonest_category(tiny_dataset, tmp_path):
    from collections import Counter

    from datagen.io import Dataset

    r = _bench("naming", "--data", tiny_dataset, "--config", REPO / "configs/model/cpu-tiny.yaml", "--train-split",
               "trainval", "--splits", "test", "--frames", "2", "--steps", "3", "--no-progress", "segment.image_scale=1")
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("namer of ") and "3 steps" in lines[0] and len(lines) == 3, r.stdout
    ds = Dataset(tiny_dataset)  # the baselines, from the frames' own labels at full size
    for line, split in zip(lines[1:], ("trainval", "test")):
        pixels, objects = Counter(), Counter()
        for ref in ds.frames(split)[:2]:
            f = ds.load(ref)
            cats = {i.id: i.category for i in f.instances}
            ids, n = np.unique(f.instance[f.instance > 0], return_counts=True)
            for i, k in zip(ids, n):
                pixels[cats[i]] += int(k)
            objects.update({cats[i] for i in ids})
        share = lambda c: 100 * max(c.values()) / sum(c.values())  # noqa: E731
        assert "object pixels " in line and f"({share(pixels):.1f}); {sum(objects.values())} objects" in line, line
        assert line.endswith(f"({share(objects):.1f})"), (line, objects)
    other = _bench("naming", "--data", tiny_dataset, "--score-data", tmp_path / "nowhere", "--splits", "test")
    assert other.returncode == 2 and len(other.stdout.strip().splitlines()) == 1 and "nowhere" in other.stdout, \
        other.stdout  # --score-data names the splits of another dataset: here one that is not there
    bad = _bench("naming", "--data", tiny_dataset, "--splits", "nosuch")
    assert bad.returncode == 2 and len(bad.stdout.strip().splitlines()) == 1 and "nosuch" in bad.stdout, bad.stdout
    import shutil

    damaged = tmp_path / "damaged"
    shutil.copytree(tiny_dataset, damaged)
    depth = sorted(damaged.glob("test/*/*/depth.exr"))[0]
    depth.write_bytes(depth.read_bytes()[:100])  # cut short
    bad = _bench("naming", "--data", damaged, "--train-split", "trainval", "--splits", "test", "--steps", "1")
    assert bad.returncode == 2 and len(bad.stdout.strip().splitlines()) == 1 and "depth.exr" in bad.stdout, \
        (bad.stdout, bad.stderr[-2000:])


def test_the_probe_section_fits_linear_probes_on_a_detectors_features(tiny_dataset, tmp_path):
    run = _tiny_detector(tiny_dataset, tmp_path)
    r = _bench("probe", "--checkpoint", run / "checkpoint.pt", "--data", tiny_dataset, "--fit-split", "trainval",
               "--fit-frames", "2", "--split", "trainval", "--frames", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith("probes fitted on ") and " queries inside parts of trainval" in lines[0], r.stdout
    for line, what, constant in ((lines[1], "front, median yaw error", "constant"),
                                 (lines[2], "category, accuracy", "commonest")):
        assert line.startswith(what) and constant in line, line
        assert "decoder feature" in line and "encoder feature" in line, line
    # fitted and scored on the same frames, every figure is its own bracket's
    for part in lines[1].split(": ", 1)[1].split("; ") + lines[2].split(": ", 1)[1].split("; "):
        scored, fitted = part.rsplit(" ", 2)[-2:]
        assert fitted == f"({scored})", part
    bad = _bench("probe", "--checkpoint", tmp_path / "none.pt", "--data", tiny_dataset)
    assert bad.returncode == 2 and len(bad.stdout.strip().splitlines()) == 1 and "none.pt" in bad.stdout


def test_the_maps_section_times_the_normal_pass_and_the_maps(tiny_dataset):
    r = _bench("maps", "--data", tiny_dataset, "--rounds", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "without the normal pass" in r.stdout and "the three maps computed and written" in r.stdout, r.stdout


def test_the_states_section_sets_k_states_against_one(cache_dir):
    r = _bench("states", "--config", str(REPO / "configs" / "test.yaml"), "--scenes", "1", "--states", "2",
               "--set", f"cache_dir={cache_dir}")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "states=1:" in r.stdout and "states=2:" in r.stdout and "bound 1.1 x 2 x one state's Cycles" in r.stdout, r.stdout
