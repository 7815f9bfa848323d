"""Watertight part meshes and occupancy samples (SPEC.md section 9)."""
import json

import numpy as np
import pytest
import trimesh

from datagen.assets.loader import load_model
from datagen.assets.procedural import build_model
from datagen.assets.procedural.builder import ModelBuilder, box, cylinder
from datagen.categories import CATEGORIES
from datagen.config import ShapeConfig
from datagen.shape.compare import DIAG, surface_distance, visible_points
from datagen.shape.cache import asset_parts, build_asset_shapes, part_pieces, to_normalized
from datagen.io import load_occupancy
from datagen.shape.occupancy import OccupancySampler
from datagen.shape.watertight import ShapeError, is_closed_volume, make_watertight

from conftest import FIXTURE_IDS, FIXTURES, needs_fixtures

pytestmark = pytest.mark.heavy
SC = ShapeConfig()


def _chamfer_pct(original: trimesh.Trimesh, result: trimesh.Trimesh) -> float:
    _, d_ba = surface_distance(original, result, n=4000)
    vis = visible_points(original, n=4000)
    d_vis = trimesh.proximity.closest_point(result, vis)[1]
    return (d_vis.mean() + d_ba.mean()) / 2 / DIAG * 100


@pytest.fixture(scope="module")
def fixture_shapes(cache_dir):
    if not FIXTURES.is_dir():
        pytest.skip(f"PartNet-Mobility fixtures not found at {FIXTURES}")
    return {mid: (load_model(FIXTURES / mid), build_asset_shapes(load_model(FIXTURES / mid), False, SC, cache_dir))
            for mid in FIXTURE_IDS}


@needs_fixtures
@pytest.mark.parametrize("mid", FIXTURE_IDS)
def test_fixture_parts_are_watertight_and_faithful(fixture_shapes, mid):
    model, path = fixture_shapes[mid]
    info = json.loads((path / "info.json").read_text())
    total = 0
    for p, entry in zip(asset_parts(model, False), info["parts"]):
        assert "error" not in entry, entry
        m = trimesh.load(path / "parts" / str(p.index) / "watertight.ply", process=False)
        assert m.is_watertight and m.is_volume
        assert np.all(np.abs(m.vertices) <= 0.5 + 2 * SC.padding)
        original = trimesh.util.concatenate([to_normalized(x, p.box_center, p.box_size) for x in part_pieces(p)])
        assert _chamfer_pct(original, m) < 1.0
        total += len(m.faces)
    assert 0.5 * SC.faces_per_instance <= total <= 1.3 * SC.faces_per_instance


@pytest.fixture(scope="module")
def procedural_models(tmp_path_factory):
    out = tmp_path_factory.mktemp("shape-proc")
    return [load_model(build_model(c, 1, out), source="procedural") for c in CATEGORIES]


def test_procedural_parts_are_exact_closed_volumes(procedural_models, cache_dir):
    assert len(procedural_models) >= 5
    for model in procedural_models:
        path = build_asset_shapes(model, True, SC, cache_dir)
        for p in asset_parts(model, True):
            m = trimesh.load(path / "parts" / str(p.index) / "watertight.ply", process=False)
            assert m.is_watertight and m.is_volume, (model.model_id, p.index)
            original = trimesh.util.concatenate([to_normalized(x, p.box_center, p.box_size) for x in part_pieces(p)])
            assert _chamfer_pct(original, m) < 1.0, (model.model_id, p.index)


def test_occupancy_of_analytic_parts(tmp_path, cache_dir):
    """A door of two boxes and a 24-sided knob, and a round door: labels match the analytic solids."""
    b = ModelBuilder("washing_machine", "proc-analytic", np.random.default_rng(0))
    b.material("body", (0.5, 0.5, 0.5))
    b.add(b.body, box((-0.3, 0, -0.3), (0.3, 0.8, 0.3)), "body")
    d1 = b.articulated("door", "hinge", "revolute", (0, 1, 0), (0.3, 0.4, 0.3), 1.5, reversed_=False)
    solids1 = [("box", (-0.28, 0.45, 0.3), (0.28, 0.78, 0.32)), ("box", (-0.05, 0.55, 0.32), (0.05, 0.6, 0.37)),
               ("cyl", (0.2, 0.6, 0.345), 0.02, 0.05)]
    d2 = b.articulated("door", "hinge", "revolute", (0, -1, 0), (-0.25, 0.25, 0.3), 1.5, reversed_=False)
    solids2 = [("cyl", (0.0, 0.22, 0.31), 0.18, 0.02)]
    for link, solids in ((d1, solids1), (d2, solids2)):
        for s in solids:
            b.add(link, box(s[1], s[2]) if s[0] == "box" else cylinder(s[1], s[2], s[3]), "body")
    built = np.concatenate([m.vertices for link in b.links for m, _ in link.pieces])
    model = load_model(b.write(tmp_path), source="procedural")
    shift = model.bounds()[0] - built.min(0)  # the loader re-centres into the canonical frame
    path = build_asset_shapes(model, False, SC, cache_dir)
    for p, solids in zip(asset_parts(model, False)[1:], (solids1, solids2)):
        o = load_occupancy(path / "parts" / str(p.index) / "occupancy.npz")
        pts, occ = o.points, o.occupied
        assert pts.dtype == np.float16 and len(pts) == SC.occupancy_points
        x = pts.astype(np.float64) * p.box_size + p.box_center - shift  # back to the builder's frame
        truth = np.zeros(len(x), dtype=bool)
        for s in solids:
            if s[0] == "box":
                truth |= np.all((x >= np.asarray(s[1]) - 1e-9) & (x <= np.asarray(s[2]) + 1e-9), axis=1)
            else:
                prism = cylinder(s[1], s[2], s[3])
                n, o = prism.face_normals, prism.triangles[:, 0]
                truth |= np.all(((x[:, None, :] - o[None]) * n[None]).sum(-1) <= 1e-9, axis=1)
        agree = (truth == occ).mean()
        assert agree >= 0.995, agree
        assert 0.05 < occ.mean() < 0.95


def test_sample_proportions_and_sigmas(cache_dir, procedural_models):
    model = procedural_models[CATEGORIES.index("refrigerator")]
    path = build_asset_shapes(model, False, SC, cache_dir)
    m = trimesh.load(path / "parts" / "1" / "watertight.ply", process=False)
    pts = load_occupancy(path / "parts" / "1" / "occupancy.npz").points
    pts = pts.astype(np.float64)
    n = len(pts)
    uniform, wide, narrow = pts[: n // 2], pts[n // 2: 3 * n // 4], pts[3 * n // 4:]
    assert np.abs(uniform).max() <= 0.5 and abs(uniform.mean()) < 0.01 and uniform.std() == pytest.approx(1 / np.sqrt(12), abs=0.01)
    for part, sigma in ((wide, 0.1), (narrow, 0.01)):
        d = trimesh.proximity.closest_point(m, part[:3000])[1]
        # |N(0, sigma)| has median 0.674 sigma; distance to the surface can only be smaller
        assert 0.5 * sigma < np.median(d) < 0.72 * sigma, (sigma, np.median(d))
    fresh, occ = OccupancySampler(m).sample(4000, np.random.default_rng(1))
    assert fresh.shape == (4000, 3) and 0.0 < occ.mean() < 1.0


def test_second_run_hits_the_cache(procedural_models, cache_dir):
    model = procedural_models[0]
    first = build_asset_shapes(model, False, SC, cache_dir)
    stamps = {f: f.stat().st_mtime_ns for f in first.rglob("*") if f.is_file()}
    again = build_asset_shapes(model, False, SC, cache_dir)
    assert again == first
    assert {f: f.stat().st_mtime_ns for f in again.rglob("*") if f.is_file()} == stamps
    other = build_asset_shapes(model, False, SC.model_copy(update={"occupancy_points": 5000}), cache_dir)
    assert other != first


def test_degenerate_parts_are_reported_not_silent(cache_dir):
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2]])
    with pytest.raises(ShapeError, match="flat"):
        make_watertight(flat, where="asset x part 2")
    bad = trimesh.creation.box()
    bad.vertices[0] = [np.nan, 0, 0]
    with pytest.raises(ShapeError, match="non-finite"):
        make_watertight(bad)
    with pytest.raises(ShapeError, match="empty"):
        make_watertight([])


def test_all_methods_give_closed_volumes_on_a_procedural_part(procedural_models):
    model = procedural_models[CATEGORIES.index("box")]
    p = asset_parts(model, False)[0]
    pieces = [to_normalized(x, p.box_center, p.box_size) for x in part_pieces(p)]
    for method in ("auto", "flood_fill", "tsdf", "alpha_wrap"):
        m = make_watertight(pieces, method, 48, 0.05)
        assert is_closed_volume(m), method
