"""The embedded procedural library: PartNet-Mobility-layout models for all ten categories."""
from __future__ import annotations

from pathlib import Path

from ...categories import CATEGORIES
from ...seeding import rng
from .builder import ModelBuilder
from .categories import MAKERS

# Bump when the generator's output changes, so caches of older libraries are not reused.
GENERATOR_VERSION = 7  # 7: manifest root relative, so a moved cache keeps working


def procedural_id(category: str, index: int) -> str:
    return f"proc-{category}-{index:04d}"


def build_model(category: str, index: int, out_dir: str | Path, seed: int = 0) -> Path:
    """Write one procedural model folder; the same (category, index, seed) gives the same files."""
    b = ModelBuilder(category, procedural_id(category, index), rng(seed, "procedural", category, index))
    MAKERS[category](b)
    return b.write(Path(out_dir))


def build_library(out_dir: str | Path, per_category: int, seed: int = 0, categories=CATEGORIES,
                  progress: bool = False) -> list[Path]:
    jobs = [(c, i) for c in categories for i in range(per_category)]
    if progress:
        from tqdm import tqdm

        jobs = tqdm(jobs, desc="procedural models", unit="model")
    from ...faults import checkpoint

    out = []
    for c, i in jobs:
        out.append(build_model(c, i, out_dir, seed))
        checkpoint("library_model")
    return out
