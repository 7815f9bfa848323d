"""The fitness run's scores: ``refmodel predict`` then ``refmodel eval`` of a model on a split with a
mask source, each into its own folder (its metrics.json marks it done), and the table of what is
scored so far.
"""
from __future__ import annotations

import json
from pathlib import Path

from fitness_plan import (MODEL, SCORES, SEG_SCORES, Job, Plan, Run, Scoring, finished, metrics_path,
                          training_stats)
from fitness_real import real_data, real_list

def scores_so_far(plan: Plan, work: Path, runs: list[Run]) -> dict:
    """The table of what is scored so far: the rows with any score, their cells that are there."""
    from refmodel.config import load_ref_config

    cfg = load_ref_config(MODEL, plan.model_overrides)
    table = {}
    for name, n, bg, sensor in [("untrained", 0, False, False), *((r.name, r.n, r.bg, r.sensor) for r in runs)]:
        described = row_of(n, bg, sensor)
        row = dict(described)
        for label in SEG_SCORES if plan.segment_only else SCORES:
            if metrics_path(work, name, label).exists():
                row[label] = json.loads(metrics_path(work, name, label).read_text())
        for k in plan.snapshots if n and not sensor else ():
            done = metrics_path(work, name, Scoring.snapshot(k).label)
            if done.exists():
                row.setdefault("curve", {})[str(k)] = json.loads(done.read_text())
        if name != "untrained" and finished(plan.trained(work, name), plan.budget(cfg)):
            row.update(training_stats(plan.trained(work, name)))
        if len(row) > len(described):
            table[name] = row
    return table


def row_of(n: int, bg: bool, sensor: bool) -> dict:
    """A table row's description: its training frames, the mask it was trained on, and the depth where
    not the exact one (``trained_depth``: a row without it trained on the exact depth, as before --sensor)."""
    return {"frames": n, "trained_mask": "none" if bg else "predicted", **({"trained_depth": "sensor"} if sensor else {})}


def run_scorings(job: Job, run: Run | None) -> tuple[Scoring, ...]:
    """What a model is scored on: the test split with the predicted mask (with --extra-bg, the
    largest size's also with none; with --sensor, also read with the sensor's depth), its own first
    frames (of the stratified list) and val.txt's (seen models, unseen views; where the dataset has
    them), and for the largest size the real-model split. Ours-BG: the same without a mask, less the
    real split (the masked detector answers for real models; without a mask its frames would cost 9
    minutes of a lane). The untrained model (``run`` None) and a second seed: the test split alone,
    what they are there for; the model trained on sensor depth: the test split with it."""
    plan = job.plan
    if run is not None and run.sensor:
        return (Scoring("test_sensor", "test", "predicted", depth="sensor"),)
    mask = "none" if run is not None and run.bg else "predicted"
    if run is None or run.seed:
        return (Scoring("test", "test", mask),)
    largest = run.n == plan.sizes[-1] and not run.bg
    tests = (Scoring("test", "test", mask),) + ((Scoring("test_bg", "test", "none"),) if plan.extra_bg and largest else ())
    tests += (Scoring("test_sensor", "test", mask, depth="sensor"),) if plan.sensor and largest else ()
    val = (job.data / "val.txt").is_file() and (job.data / "val.txt").read_text().strip()
    return (*tests, Scoring("train", str(job.train_list), mask, min(plan.train_frames, run.n)),
            *((Scoring("val", "val", mask, plan.train_frames),) if val else ()),
            *(real_scoring(job, "real", mask) if largest else ()))


def real_scoring(job: Job, label: str, mask: str) -> tuple[Scoring, ...]:
    """The real-model split's scoring (every frame of WORK/real), where it was generated."""
    listing = real_list(job)
    return (Scoring(label, str(listing), mask, data=str(real_data(job))),) if listing.exists() else ()


def score_run(job: Job, run: Run | None, seg: Path) -> dict:
    """A run's scores (``run_scorings``; ``run`` None: the untrained model's), and with --snapshots
    the test split's at each snapshot."""
    name, n, bg = ("untrained", 0, False) if run is None else (run.name, run.n, run.bg)
    row = row_of(n, bg, run is not None and run.sensor)
    scorings = run_scorings(job, run)
    for label in set(SCORES) - {sc.label for sc in scorings}:
        job.steps.run(f"eval-{name}-{label}", [])  # not scored: the progress bar counts it
    for sc in scorings:
        done = metrics_path(job.work, name, sc.label)
        job.steps.run(f"eval-{name}-{sc.label}", predict_and_eval(job, name, sc, seg), done)
        row[sc.label] = json.loads(done.read_text())
    for k in job.plan.snapshots if n and not bg and "trained_depth" not in row else ():
        scored = score_snapshot(job, name, k, seg)
        if scored:
            row.setdefault("curve", {})[str(k)] = scored
    return row


def score_masks(job: Job, name: str, n: int, seg: Path) -> dict:
    """A segmentation model's masks on the test split and on its own first frames: ``refmodel
    predict --oracle`` (the ground truth's parts, only the mask is the model's), then eval's mask IoU."""
    row = {}
    own = min(job.plan.train_frames, n) if n else job.plan.train_frames
    for sc in (Scoring("seg_test", "test", "predicted"), Scoring("seg_train", str(job.train_list), "predicted", own),
               *real_scoring(job, "seg_real", "predicted")):
        done = metrics_path(job.work, name, sc.label)
        job.steps.run(f"eval-{name}-{sc.label}", predict_and_eval(job, name, sc, seg), done)
        row[sc.label] = json.loads(done.read_text())
    return row


def score_snapshot(job: Job, name: str, k: int, seg: Path, counted: bool = True) -> dict | None:
    """The test split's scores of a run's checkpoint at step ``k``; None where it was not kept
    (trained before --snapshots asked for it)."""
    from refmodel.train import snapshot_path

    sc = Scoring.snapshot(k)
    done = metrics_path(job.work, name, sc.label)
    if not done.exists() and not snapshot_path(job.run_dir(name) / "checkpoint.pt", k).exists():
        job.steps.run(f"eval-{name}-{sc.label}", [], counted=counted)
        return None
    job.steps.run(f"eval-{name}-{sc.label}", predict_and_eval(job, name, sc, seg), done, counted)
    return json.loads(done.read_text())


def predict_and_eval(job: Job, name: str, sc: Scoring, seg: Path) -> list[list]:
    """Predict the split (its first ``frames``) with a mask source, then eval."""
    pred, ev = job.work / "pred" / f"{name}-{sc.label}", metrics_path(job.work, name, sc.label).parent
    some = ["--frames", sc.frames] if sc.frames else []
    data, split = sc.data or job.data, sc.split
    from refmodel.train import snapshot_path

    ckpt = job.run_dir(name) / "checkpoint.pt"
    ckpt = snapshot_path(ckpt, sc.step) if sc.step else ckpt
    model = ["--oracle"] if sc.label in SEG_SCORES else ["--checkpoint", ckpt]
    seg_args = ["--seg-checkpoint", seg] if sc.mask == "predicted" else []
    from refmodel.predict import DONE_FILE

    depth = [f"data.depth={sc.depth}"] if sc.depth != "exact" else []
    predict = [["refmodel", "predict", *model, *seg_args,
                "--mask", sc.mask, "--data", data, "--split", split, "--out", pred, "--no-progress", *some,
                *job.plan.predict_overrides, *depth]]
    # a run stopped in eval goes on with eval: its predictions are all there
    masks = ["--mask-only"] if sc.label in SEG_SCORES else []  # a segmentation model's score: its masks
    return ([] if (pred / DONE_FILE).is_file() else predict) + [
        ["refmodel", "eval", "--data", data, "--pred", pred, "--split", split, "--out", ev, "--name",
         f"{name} {sc.label}", *some, *masks]]
