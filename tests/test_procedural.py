"""The embedded procedural library: all ten categories, PartNet-Mobility layout, read back by the loader."""
import json
from collections import Counter

import numpy as np
import pytest

from datagen.assets.loader import load_model
from datagen.assets.procedural import build_model
from datagen.categories import CATEGORIES, JOINT_TYPES, PART_COUNT_RANGE

SEEDS = 40


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    out = tmp_path_factory.mktemp("proc")
    models = {c: [load_model(build_model(c, i, out), source="procedural") for i in range(SEEDS)] for c in CATEGORIES}
    return out, models


@pytest.mark.parametrize("category", CATEGORIES)
def test_part_counts_span_the_papers_range(library, category):
    _, models = library
    counts = Counter(len(m.articulated) for m in models[category])
    lo, hi = PART_COUNT_RANGE[category]
    assert min(counts) == lo and max(counts) == hi, counts
    assert counts.most_common(1)[0][0] in (lo, lo + 1)


@pytest.mark.parametrize("category", CATEGORIES)
def test_joint_types_follow_the_papers_table(library, category):
    _, models = library
    types = {p.joint.type for m in models[category] for p in m.articulated}
    assert types <= set(JOINT_TYPES[category])
    assert "revolute" in types


@pytest.mark.parametrize("category", CATEGORIES)
def test_models_are_closed_at_rest_and_front_facing(library, category):
    """The generator models everything closed at q=0 (some URDFs written closed at the upper limit)."""
    _, models = library
    signs = set()
    for m in models[category]:
        b = m.bounds()
        assert b[0][1] == pytest.approx(0, abs=1e-9) and abs(b[0][0] + b[1][0]) < 1e-9
        for p in m.articulated:
            assert p.joint.q_closed == 0.0, (m.model_id, p.name)
            signs.add(p.joint.sign)
            assert np.linalg.norm(p.joint.axis) == pytest.approx(1.0)
    assert signs == {1.0, -1.0}  # both URDF conventions occur and are re-signed


def test_variants_differ_by_seed(library):
    _, models = library
    assert set(models) == set(CATEGORIES)
    for c in CATEGORIES:
        sizes = {tuple(np.round(m.bounds()[1] - m.bounds()[0], 3)) for m in models[c]}
        assert len(sizes) > SEEDS // 2, c


def test_partnet_layout_files(library):
    out, models = library
    d = out / models["oven"][0].model_id
    for f in ("mobility.urdf", "meta.json", "semantics.txt", "mobility_v2.json"):
        assert (d / f).exists()
    assert json.loads((d / "meta.json").read_text())["model_cat"] == "Oven"
    objs = list((d / "textured_objs").glob("*.obj"))
    assert objs and all(o.with_suffix(".mtl").exists() for o in objs)
    assert "vt " in objs[0].read_text()
    sem = (d / "semantics.txt").read_text().split("\n")[0].split()
    assert sem[1] == "heavy"


def test_knobs_buttons_and_turntables_are_frozen(library):
    _, models = library
    reasons = Counter(f["reason"] for c in ("oven", "microwave", "washing_machine", "safe") for m in models[c]
                      for f in m.frozen)
    assert reasons["continuous joint"] > 0 and reasons["label 'button'"] > 0 and reasons["below an articulated part"] > 0


def test_same_seed_same_files(tmp_path):
    a = build_model("storage", 7, tmp_path / "a")
    b = build_model("storage", 7, tmp_path / "b")
    files = [f for f in sorted(a.rglob("*")) if f.is_file()]
    assert len(files) >= 5 and len(files) == sum(1 for f in b.rglob("*") if f.is_file())
    for f in files:
        assert f.read_bytes() == (b / f.relative_to(a)).read_bytes(), f
