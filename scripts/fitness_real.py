"""The fitness run's real-model test split: the 20 PartNet-Mobility fixtures of ../shared (both
folders) rendered with configs/fitness.yaml's camera, resolution, lighting and render settings,
each model leading one scene, one camera a scene (20 frames, ``REAL_CAMERAS``). Every frame is of
a model the procedural training never saw, so both of the dataset's splits are test frames here
(``WORK/lists/real.txt`` lists them all); the models keep their own textures in the test split, as the paper's test set does.

Absent where ../shared is (the product runs without it): the report then says so.
"""
from __future__ import annotations

from pathlib import Path

from check_fixtures import FIXTURE_DIRS, link_fixtures
from fitness_plan import DATA, REAL_CAMERAS, Job, complete, write_list


def available() -> bool:
    return all(d.is_dir() for d in FIXTURE_DIRS)


def real_data(job: Job) -> Path:
    """Beside the procedural frames (WORK/real; a run on another's frames, --data, reuses its real ones)."""
    return job.data.parent / "real"


def real_list(job: Job) -> Path:
    return job.work / "lists" / "real.txt"


def overrides(models: Path) -> list[str]:
    """One camera a scene in both splits, whatever the fitness config gives a split of its own."""
    return ["assets.source=partnet", f"assets.partnet_dir={models}", "scene.cover=models", f"camera.per_scene={REAL_CAMERAS}",
            *(f"splits.{s}.cameras={REAL_CAMERAS}" for s in ("trainval", "test"))]


def generate_real(job: Job) -> Path | None:
    """The real frames (a step, resumable) and their list; None where the plan has none or the
    fixtures are absent."""
    if not (job.plan.real and available()):
        return None
    from datagen.assets.library import resolve_manifest
    from datagen.config import load_config

    data = real_data(job)
    if complete(data):
        job.steps.run("generate-real", [], data / "dataset.json")
    else:
        models = data.with_name("real-models")
        link_fixtures(models, job.plan.real_models)
        over = overrides(models) + job.plan.real_overrides
        man = resolve_manifest(load_config(DATA, over), progress=False)
        counts = [f"splits.{s}.scenes={sum(m.split == s for m in man.models)}" for s in ("trainval", "test")]
        job.steps.run("generate-real", [["datagen", "generate", "--config", DATA, "--out", data, "--resume",
                                         "--no-progress", *over, *counts]])
    listing = real_list(job)
    if not listing.exists():
        from datagen.io import Dataset

        frames = Dataset(data).frames()  # both splits: every model is unseen by the procedural training
        write_list(listing, (f"{r.split}/{r.scene}/{r.frame}" for r in frames))
    return data
