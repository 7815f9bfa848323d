"""The fitness report (scripts/fitness.py): training figures from a log.jsonl with a resume in it, the claim's verdict,
the runs of --seeds, and --status of a run under way."""
import json
import sys

from conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
import fitness_lanes  # noqa: E402
import fitness_plan  # noqa: E402
import fitness_report  # noqa: E402
import fitness_scoring  # noqa: E402


def _row(step, rate, data_s=0.1):
    return {"step": step, "steps_per_s": rate, "data_s": data_s, "model_s": 1.0, "data_share": data_s / (1 + data_s)}


def test_a_resume_drops_the_rows_of_the_steps_it_redoes_and_the_pause_in_them():
    plain = [_row(s, 1.0) for s in range(10, 70, 10)]
    # stopped at 45 after a long pause (10 steps in 1,000 s), resumed from the checkpoint at 20
    resumed = [_row(10, 1.0), _row(20, 1.0), _row(30, 1.0), _row(40, 0.01, 9.0),
               _row(30, 1.0), _row(40, 1.0), _row(50, 1.0), _row(60, 1.0)]
    assert [r["step"] for r in fitness_plan.kept_rows(resumed)] == [10, 20, 30, 40, 50, 60]
    assert fitness_plan.train_seconds(resumed) == fitness_plan.train_seconds(plain) == 60.0
    assert fitness_plan.data_share(resumed) == fitness_plan.data_share(plain)


def _scored(frames, map50, agnostic50=0.0):
    return {"frames": frames, "test": {"part_map": {"@50": map50}, "part_map_agnostic": {"@50": agnostic50}}}


def test_the_claim_holds_only_where_each_step_beats_the_seeds_spread_and_the_largest_beats_untrained():
    untrained = {"untrained": _scored(0, 0.0)}
    rising = {**untrained, "n30": _scored(30, 0.01), "n120": _scored(120, 0.05),
              "n480": _scored(480, 0.12, 0.2), "n480-seed1": _scored(480, 0.10, 0.1)}
    lines = fitness_report.verdict(rising)
    assert "**holds**" in lines[0] and "480 frames 11.00 (12.00, 10.00)" in lines[0] and "spread 2.00" in lines[0]
    assert "**not met**" in lines[-1] and "reached 12.00%, 10.00%" in lines[-1]
    # a step no larger than the spread
    assert "**not shown**" in fitness_report.verdict({**rising, "n120": _scored(120, 0.02)})[0]
    # the 1,500-step run of docs/FITNESS.md: falling with the frames
    falling = {**untrained, "n30": _scored(30, 0.0050), "n120": _scored(120, 0.0027),
               "n480": _scored(480, 0.0014), "n480-seed1": _scored(480, 0.0011)}
    assert "**not shown**" in fitness_report.verdict(falling)[0] and "steps -0.23, -0.15" in fitness_report.verdict(falling)[0]
    # every seed a size, the widest spread counts; the targets met only by every seed of the largest
    wide = {**rising, "n30-seed1": _scored(30, 0.06), "n120-seed1": _scored(120, 0.05)}
    assert "**not shown**" in fitness_report.verdict(wide)[0] and "spread 5.00" in fitness_report.verdict(wide)[0]
    strong = {**untrained, "n30": _scored(30, 0.1), "n120": _scored(120, 0.2), "n480": _scored(480, 0.4, 0.2),
              "n480-seed1": _scored(480, 0.35, 0.25)}
    assert "**holds**" in fitness_report.verdict(strong)[0] and "**met**" in fitness_report.verdict(strong)[-1]
    assert "not judged yet" in fitness_report.verdict({**untrained, "n30": _scored(30, 0.1), "n120": _scored(120, 0.2)})[0]
    # a run under way scores the untrained model at its end: rising sizes are not yet judged, falling ones are
    assert "**not judged yet** (the sizes rise; the untrained model is not scored yet)" in fitness_report.verdict(
        {k: v for k, v in strong.items() if k != "untrained"})[0]
    assert "**not shown**" in fitness_report.verdict({k: v for k, v in falling.items() if k != "untrained"})[0]


def test_seeds_give_every_size_its_seeds_and_one_seed_keeps_a_second_for_the_largest():
    plan = fitness_plan.Plan([30, 120, 480])
    assert [r.name for r in plan.runs()] == ["n30", "n120", "n480", "n480-seed1", "n480-bg"]
    plan.seeds = 2
    assert [r.name for r in plan.runs()] == ["n30", "n30-seed1", "n120", "n120-seed1", "n480", "n480-seed1", "n480-bg"]
    plan.bg = False  # --no-bg: no Ours-BG model either
    assert [r.name for r in plan.runs()][-1] == "n480-seed1"


def test_a_second_driver_on_the_same_work_folder_stops_at_once_with_one_line(tmp_path):
    import os
    import subprocess

    from datagen.fileio import OutputLock

    with OutputLock(tmp_path, "fitness run", ".fitness.lock"):  # what a running driver holds
        r = subprocess.run([sys.executable, str(REPO / "scripts" / "fitness.py"), "--tiny", "--work", str(tmp_path),
                            "--no-progress"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip() == (
        f"fitness: {tmp_path} is being written by another fitness run (pid {os.getpid()}); wait for it to end or "
        "choose another --work"), r.stderr[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing begun, the lock file gone with its holder


def test_status_reads_each_detectors_steps_pace_and_loss_and_each_lanes_time_left(tmp_path):
    plan = fitness_plan.Plan([30, 120], steps=100, model_overrides=["train.max_steps=100"], bg=False)
    run = tmp_path / "runs" / "n30"
    run.mkdir(parents=True)
    # resumed from step 20 after a pause, and a line being written when it is read
    rows = [_row(10, 0.5), _row(20, 0.5), _row(30, 0.01), _row(30, 0.5), _row(40, 0.25)]
    for r, loss in zip(rows, (50, 40, 99, 30, 20)):
        r["total"] = loss
    (run / "log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + '\n{"step": 5')
    p = fitness_lanes.progress(run)
    assert (p.step, p.seconds_per_step, p.loss) == (40, 2.0, 35.0)
    lines = fitness_lanes.status(plan, tmp_path, lanes=2, now=p.logged_at + 120)
    assert lines[0].endswith(": 3 detectors of 100 steps in 2 lanes")
    assert lines[3].split() == ["n30", "40", "/", "100", "2.00", "35.0", "–"]
    # dealt by estimated seconds (n120 also scores the real split); lane 2 at its own pace, lane 1, not
    # started, at the pace known
    assert lines[-2] == "lane 1 (n30, n120-seed1): 160 steps left, about 0.1 h at 2.00 s a step, then its scores, " \
                        "last logged 2 min ago"
    assert lines[-1] == "lane 2 (n120): 100 steps left, about 0.1 h at 2.00 s a step, then its scores"
    # with snapshots: the curve's next point, 25 steps (n30 passed it), each lane's steps to it
    plan.snapshots = (25, 50)
    lines = fitness_lanes.status(plan, tmp_path, lanes=2, now=p.logged_at + 120)
    assert lines[-1] == ("next point of the curve, every model at 25 steps: lane 1 25 steps (about 0.0 h), "
                         "lane 2 25 steps (about 0.0 h), then their scores")
    (run / "log.jsonl").write_text(json.dumps({**_row(40, 0.5), "total": 9}) + "\n")
    for other in ("n120", "n120-seed1"):
        (tmp_path / "runs" / other).mkdir()
        (tmp_path / "runs" / other / "log.jsonl").write_text(json.dumps({**_row(30, 0.5), "total": 9}) + "\n")
    assert fitness_lanes.status(plan, tmp_path, lanes=2, now=p.logged_at)[-1] == (
        "next point of the curve, every model at 50 steps: lane 1 30 steps (about 0.0 h), lane 2 20 steps "
        "(about 0.0 h), then their scores")


def test_the_learning_curve_reads_each_snapshots_test_scores_and_judges_the_claim_at_each(tmp_path):
    plan = fitness_plan.Plan([30, 120], steps=100, seeds=2, snapshots=(25, 50))
    # at 25 steps 30 frames lead; by the end 120 frames do, each step more than the seeds' spread
    table = {"untrained": _scored(0, 0.0)}
    for name, n, early, late in (("n30", 30, 0.05, 0.02), ("n30-seed1", 30, 0.04, 0.03),
                                 ("n120", 120, 0.01, 0.10), ("n120-seed1", 120, 0.02, 0.11)):
        table[name] = {**_scored(n, late), "steps": 100, "curve": {"25": _scored(n, early)["test"]}}
    lines = fitness_report.curve_lines(table, plan)
    assert "| model | training frames | 25 steps | 50 steps | 100 steps |" in lines
    assert "| n30 | 30 | 5.00 / 0.00 | – | 2.00 / 0.00 |" in lines
    at = {k: next(x for x in lines if x.startswith(f"At {k} steps: ")) for k in (25, 50)}
    assert "**not shown**" in at[25] and "steps -3.00" in at[25]
    assert "not judged yet" in at[50]  # nothing scored there
    assert "**holds**" in fitness_report.verdict(table)[0]
    fitness_report.plot_curve(table, tmp_path / "curve.png", plan)
    assert (tmp_path / "curve.png").stat().st_size > 10_000
    assert fitness_plan.score_labels(plan) == ("test", "test_bg", "train", "val", "real", "test_sensor", "test-25", "test-50")


def test_a_report_under_way_links_each_picture_once_it_is_drawn(tmp_path):
    """The run's section links its curve; the plot against training frames once a trained model has
    its end scores (before, it would be empty), the predictions sheet at the run's end: each by the
    first report that finds it (under the table), and only once; text around is kept."""
    plan = fitness_plan.Plan([30, 120], steps=100, seeds=2, snapshots=(25,))
    md, images = tmp_path / "FITNESS.md", tmp_path / "images"
    images.mkdir()
    md.write_text("# Notes\n")
    plot, sheet, curve = (images / f"fitness-100steps{end}" for end in (".png", "-predictions.jpg", "-curve.png"))
    table = {"untrained": _scored(0, 0.0), "n30": {"frames": 30, "curve": {"25": _scored(30, 0.01)["test"]}}}
    assert fitness_report.write_report(table, tmp_path, tmp_path, plan) == [md, curve]
    under_way = md.read_text()
    assert "## Trained for 100 detector steps" in under_way and "(images/fitness-100steps.png)" not in under_way
    assert "(images/fitness-100steps-curve.png)" in under_way and "predictions.jpg" not in under_way
    md.write_text(under_way + "\nmy words\n")
    table["n30"].update({**_scored(30, 0.02), "steps": 100})
    assert fitness_report.write_report(table, tmp_path, tmp_path, plan) == [md, plot, curve]
    sheet.write_bytes(b"jpg")
    for _ in range(2):
        fitness_report.tables(table, md, plot, sheet, curve, plan)
    done = md.read_text()
    assert done.count("(images/fitness-100steps-predictions.jpg)") == 1 and done.count("(images/fitness-100steps.png)") == 1
    assert done.index("(images/fitness-100steps-predictions.jpg)") > done.index("<!-- /fitness table-100steps -->")
    assert done.startswith("# Notes") and done.endswith("my words\n")


def test_snapshots_must_be_steps_below_the_budget_and_counts_at_least_1():
    import subprocess

    for option, value, says in (("--snapshots", "6000,x", "must be steps, comma-separated"),
                                ("--snapshots", "0", "must be at least 1"),
                                ("--snapshots", "100,450", "must be below the detector's budget (450 steps)"),
                                ("--steps", "-5", "--steps -5: must be at least 1"),  # a traceback before
                                ("--steps", "0", "--steps 0: must be at least 1"),  # the config's budget before
                                ("--lanes", "0", "--lanes 0: must be at least 1"),
                                ("--own-frames", "0", "--own-frames 0: must be at least 1")):
        r = subprocess.run([sys.executable, str(REPO / "scripts" / "fitness.py"), option, value, "--status"],
                           cwd=REPO, capture_output=True, text=True)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and says in r.stderr, r.stderr[-2000:]


def test_a_file_for_the_work_report_or_data_folder_is_one_line_exit_2(tmp_path):
    import subprocess

    f = tmp_path / "f.txt"
    f.write_text("x")
    for option, extra in (("--report", ["--report-only", "--work", str(tmp_path / "w")]), ("--work", ["--status"]),
                          ("--data", ["--status", "--work", str(tmp_path / "w")])):
        r = subprocess.run([sys.executable, str(REPO / "scripts" / "fitness.py"), *extra, option, str(f)],
                           cwd=REPO, capture_output=True, text=True)  # --report a file: a traceback before
        assert r.returncode == 2 and r.stderr.strip() == f"fitness: {option} {f}: a file is where a folder must be", \
            r.stderr[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]


def test_status_into_a_closed_pipe_ends_without_a_traceback(tmp_path):
    """``fitness.py --status | head``: the reader gone before the lines come."""
    import subprocess

    p = subprocess.Popen([sys.executable, str(REPO / "scripts" / "fitness.py"), "--work", str(tmp_path / "w"),
                          "--status"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    p.stdout.close()  # long before the interpreter has imported the driver and printed anything
    err = p.stderr.read()
    assert p.wait() == 0 and "Traceback" not in err and "BrokenPipe" not in err, err[-2000:]


def test_the_stratified_order_covers_every_category_before_train_txt_does(tiny_dataset):
    from datagen.io import Dataset

    ds = Dataset(tiny_dataset)
    train = [f"{r.split}/{r.scene}/{r.frame}" for r in ds.frames("train")]
    order = fitness_plan.stratified_order(tiny_dataset)
    assert sorted(order) == sorted(train)  # the same frames, each once
    cats = {f"{r.split}/{r.scene}/{r.frame}": {i.category for i in ds.load(r).instances} for r in ds.frames("train")}
    every = set().union(*cats.values())

    def covering(keys):  # the shortest prefix holding every category
        return next(k for k in range(1, len(keys) + 1) if set().union(*(cats[x] for x in keys[:k])) == every)

    assert covering(order) <= covering(train) and len(every) >= 3
    assert fitness_plan.stratified_order(tiny_dataset) == order  # deterministic


def test_a_plan_over_its_days_budget_is_refused_before_it_starts(tmp_path):
    import subprocess

    r = subprocess.run([sys.executable, str(REPO / "scripts" / "fitness.py"), "--work", str(tmp_path / "w"),
                        "--steps", "24000", "--no-progress"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr[-2000:]
    assert "over its budget of 2.5 h" in r.stderr and not (tmp_path / "w").exists()


def test_the_real_models_verdict_reads_the_largest_sizes_masks_on_both_splits():
    def row(n, test, real, trained="predicted"):
        return {"frames": n, "trained_mask": trained, "seg_test": {"mask": {"iou": test}},
                "seg_real": {"mask": {"iou": real}}}

    table = {"untrained": row(0, 0.1, 0.1), "n30": row(30, 0.5, 0.1), "n480": row(480, 0.80, 0.74),
             "n480-seed1": row(480, 0.84, 0.70), "n480-bg": row(480, 0.1, 0.0, "none")}
    line = fitness_report.real_gap(table)
    assert "mask IoU 72.0 on the 20 PartNet-Mobility models against 82.0" in line and "-10.0 points" in line
    assert "**met**" in line and "mean of 2 seeds" in line  # Ours-BG is not a seed of the largest size
    table["n480"] = row(480, 0.80, 0.60)
    assert "**not met**" in fitness_report.real_gap(table)
    assert "not scored yet" in fitness_report.real_gap({"n30": {"frames": 30}})


def test_lanes_are_dealt_by_their_estimated_seconds_and_the_default_plan_fits_its_day():
    from refmodel.config import load_ref_config

    cfg = load_ref_config(fitness_plan.MODEL)
    plan = fitness_plan.Plan.full()
    lanes = fitness_plan.lanes_of(plan, cfg, 2)
    assert sorted(r.name for lane in lanes for r in lane) == sorted(r.name for r in plan.runs())  # each run once
    assert all(lane == sorted(lane, key=plan.runs().index) for lane in lanes)  # in the plan's order within a lane
    seconds = [sum(fitness_plan.run_seconds(plan, cfg, r) for r in lane) for lane in lanes]
    longest_run = max(fitness_plan.run_seconds(plan, cfg, r) for r in plan.runs())
    assert max(seconds) - min(seconds) <= longest_run
    # the dealing with the shortest longest lane at the clean run's pace: the largest masked model (the slowest,
    # scored on the real split too) beside the smallest, the three others together (the old dealing, the largest
    # beside Ours-BG, made the three others' lane 11 minutes longer)
    assert [[r.name for r in lane] for lane in lanes] == [["n30", "n480"], ["n120", "n480-seed1", "n480-bg"]]
    hours = fitness_plan.estimate_hours(plan, cfg, 2, 600)  # configs/fitness.yaml: 540 trainval and 60 test frames
    assert hours["total"] <= fitness_plan.DAY_BUDGET_HOURS, hours  # `make fitness` runs without --budget-hours


def test_a_scoring_stopped_in_eval_goes_on_with_eval_alone(tmp_path):
    """predict writes predicted.json last; a scoring whose predictions are all there only evaluates."""
    plan = fitness_plan.Plan.tiny()
    job = fitness_plan.Job(plan, tmp_path, tmp_path / "data", fitness_plan.Steps(tmp_path, 1, False))
    sc = fitness_plan.Scoring("test", "test", "predicted")
    first = fitness_scoring.predict_and_eval(job, "n2", sc, tmp_path / "seg.pt")
    assert [c[:2] for c in first] == [["refmodel", "predict"], ["refmodel", "eval"]]
    pred = tmp_path / "pred" / "n2-test"
    pred.mkdir(parents=True)
    (pred / "predicted.json").write_text("{}")
    again = fitness_scoring.predict_and_eval(job, "n2", sc, tmp_path / "seg.pt")
    assert [c[:2] for c in again] == [["refmodel", "eval"]] and again[0] == first[1]


def test_sensor_adds_a_model_trained_on_it_and_a_score_and_refuses_frames_without_it(tmp_path, tiny_dataset):
    import subprocess

    plan = fitness_plan.Plan.full()
    plan.sensor = True
    assert [r.name for r in plan.runs()][-2:] == ["n480-bg", "n480-sensor"]
    sensor = plan.runs()[-1]
    assert sensor.overrides == ["data.depth=sensor"] and fitness_plan.Run(480, bg=True).overrides == ["data.mask=none"]
    # its score: the test split read with the sensor's depth; the largest exact model gets that score too
    assert fitness_plan.scored_frames(plan, sensor) == {"masked": fitness_plan.TEST_FRAMES, "unmasked": 0}
    plain = fitness_plan.Plan.full()
    largest = fitness_plan.Run(480)
    gap = fitness_plan.scored_frames(plan, largest)["masked"] - fitness_plan.scored_frames(plain, largest)["masked"]
    assert gap == fitness_plan.TEST_FRAMES
    # frames generated without the sensor cannot be read with it: one line, exit 2, nothing written
    assert fitness_plan.sensor_missing(tiny_dataset) and not fitness_plan.sensor_missing(tmp_path / "none")
    work = tmp_path / "w"
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "fitness.py"), "--work", str(work), "--data",
                        str(tiny_dataset), "--sensor", "--no-progress"], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr[-2000:]
    assert "has no sensor depth" in r.stderr and "sensor.kind=stereo" in r.stderr and not work.exists()


def test_the_real_split_renders_one_camera_a_scene_whatever_a_split_of_the_fitness_config_has(tmp_path):
    """configs/fitness.yaml gives its test split 2 cameras of its own; the real models get one a scene."""
    import fitness_real

    from datagen.config import load_config

    plain = load_config(fitness_plan.DATA)
    assert plain.cameras_per_scene("test") > 1  # what the real split's overrides must undo
    cfg = load_config(fitness_plan.DATA, fitness_real.overrides(tmp_path))
    assert [cfg.cameras_per_scene(s) for s in ("trainval", "test")] == [fitness_real.REAL_CAMERAS] * 2 == [1, 1]
