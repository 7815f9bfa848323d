"""Shared fixtures: the real PartNet-Mobility models in ../shared, a private cache, a tiny dataset."""
from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import pytest

warnings.filterwarnings("ignore", message=".*libvulkan.*")

if os.environ.get("PYTEST_XDIST_WORKER"):
    # make test runs two test processes on the machine's cores: one OpenMP thread each for torch
    # (its threads busy-wait, and two processes of two threads on two cores slow each other tenfold)
    os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
FIXTURES = SHARED / "fixtures" / "partnet_mobility"
FIXTURE_IDS = sorted(p.name for p in FIXTURES.iterdir()) if FIXTURES.is_dir() else []

needs_fixtures = pytest.mark.skipif(
    not FIXTURES.is_dir(), reason=f"PartNet-Mobility fixtures not found at {FIXTURES} (../shared is absent)")


@pytest.fixture(scope="session", autouse=True)
def no_temp_folder_left():
    """The test process itself leaves no temp folder of ours behind (Blender's session folder goes at exit)."""
    yield
    from datagen.fileio import TMP_PREFIX

    left = [p.name for p in Path(tempfile.gettempdir()).glob(f"{TMP_PREFIX}*-{os.getpid()}-*")
            if not p.name.startswith(f"{TMP_PREFIX}blender-")]
    assert not left, f"temp folders the tests left in {tempfile.gettempdir()}: {left}"


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cache")
    os.environ["DATAGEN_CACHE"] = str(d)
    return d


@pytest.fixture(scope="session")
def test_config(cache_dir):
    from datagen.config import load_config

    return load_config(REPO / "configs" / "test.yaml", [f"cache_dir={cache_dir}"])


@pytest.fixture(scope="session")
def manifest(test_config):
    from datagen.assets.library import resolve_manifest

    return resolve_manifest(test_config, progress=False)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory, test_config) -> Path:
    """A dataset from configs/test.yaml (3 scenes, 6 frames), generated once per session."""
    from datagen.pipeline import RunOptions, generate

    out = tmp_path_factory.mktemp("tiny") / "ds"
    generate(test_config, out, RunOptions(progress=False))
    return out


@pytest.fixture(scope="session")
def fixture_models():
    from datagen.assets.loader import load_model

    if not FIXTURES.is_dir():
        pytest.skip(f"PartNet-Mobility fixtures not found at {FIXTURES} (../shared is absent)")
    return {mid: load_model(FIXTURES / mid) for mid in FIXTURE_IDS}
