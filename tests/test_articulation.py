"""Instance augmentation: flip, anisotropic resize and articulation keep joints consistent."""
import numpy as np
import pytest

from datagen.articulation.instance import make_instance, sample_instance
from datagen.config import AugmentConfig
from datagen.geometry import transform_points

from conftest import needs_fixtures

pytestmark = needs_fixtures
FLIP = np.diag([-1.0, 1, 1, 1])


def _line_distance(points, origin, axis):
    v = points - origin
    return np.linalg.norm(v - np.outer(v @ axis, axis), axis=1)


@pytest.mark.parametrize("mid", ["11700", "11178", "7119", "20279", "102155", "101564"])
def test_flip_mirrors_the_motion_and_keeps_opening_positive(fixture_models, mid):
    m = fixture_models[mid]
    plain = make_instance(m, False, np.ones(3))
    flipped = make_instance(m, True, np.ones(3))
    assert len(plain.parts) > 1 and len(flipped.parts) == len(plain.parts)  # an articulated part to compare
    for a, b in zip(plain.parts[1:], flipped.parts[1:]):
        pts = a.points(0.0, 2000)
        assert np.allclose(b.points(0.0, 2000), pts * [-1, 1, 1], atol=1e-9)
        assert b.state_max == pytest.approx(a.state_max, abs=1e-6)
        for d in (0.2, 0.5 * a.state_max, a.state_max):
            # the mirrored part at state d is the mirror image of the part at state d
            assert np.allclose(b.points(d, 2000), a.points(d, 2000) * [-1, 1, 1], atol=1e-6)


@pytest.mark.parametrize("mid", ["11700", "11178", "7119", "101564", "103480"])
def test_resized_hinge_stays_a_hinge(fixture_models, mid):
    """Vertices on the hinge line before resizing lie on the transformed axis after it."""
    m = fixture_models[mid]
    scale = np.array([0.6, 1.4, 0.8])
    unit = make_instance(m, False, np.ones(3))
    big = make_instance(m, False, scale)
    checked = 0
    for a, b in zip(unit.parts[1:], big.parts[1:]):
        pts = a.points(0.0, 100000)
        near = pts[_line_distance(pts, np.asarray(a.origin), np.asarray(a.axis)) < 0.02]
        if len(near) < 3:
            continue
        scaled = near * scale
        assert _line_distance(scaled, np.asarray(b.origin), np.asarray(b.axis)).max() < 0.02 * scale.max() + 1e-6
        # and those points do not move when the part opens
        moved = transform_points(b.motion(0.7 * b.state_max), scaled)
        assert np.abs(moved - scaled).max() < 0.03 * scale.max() * 0.7 * b.state_max + 1e-6
        checked += 1
    assert checked == len(big.parts) - 1


def test_prismatic_limit_scales_with_the_instance(fixture_models):
    m = fixture_models["20279"]
    a = make_instance(m, False, np.ones(3)).parts[1]
    b = make_instance(m, False, [1.0, 1.0, 1.7]).parts[1]
    assert a.joint_type == "prismatic"
    assert b.state_max == pytest.approx(a.state_max * 1.7)
    assert np.allclose(b.axis, [0, 0, 1], atol=1e-6)
    # the drawer front slides along the axis by exactly the state
    p0, p1 = b.points(0.0, 500), b.points(0.2, 500)
    assert np.allclose(p1 - p0, 0.2 * np.asarray(b.axis), atol=1e-9)


@pytest.mark.parametrize("mid", ["11700", "7201"])
def test_dmax_stops_bottom_hinged_doors_at_the_floor(fixture_models, mid):
    cfg = AugmentConfig()
    m = fixture_models[mid]
    inst = make_instance(m, False, [0.55, 0.75, 0.55], cfg=cfg)
    door = inst.parts[1]
    assert door.state_max < np.radians(135) - 1e-3
    for d in np.linspace(0, door.state_max, 30):
        assert door.points(d, 20000)[:, 1].min() >= -1e-6
    assert door.points(door.state_max + 0.02, 20000)[:, 1].min() < 0


def test_side_doors_get_the_full_135_degrees(fixture_models):
    inst = make_instance(fixture_models["11178"], False, np.ones(3))
    assert inst.parts[1].state_max == pytest.approx(np.radians(135))


def test_resize_keeps_proportions_within_bounds(fixture_models):
    """proportional resize: over many draws every side ratio changes by a factor within
    ``proportion`` and the overall size (geometric mean of the sides) stays in the category's range."""
    from datagen.articulation.instance import overall_size_range, sample_scale

    cfg = AugmentConfig()
    p0, p1 = cfg.proportion
    rng = np.random.default_rng(1)
    changes = []
    for k in range(600):
        m = fixture_models[sorted(fixture_models)[k % len(fixture_models)]]
        s = sample_scale(m, rng, cfg)
        size = m.bounds()[1] - m.bounds()[0]
        for i in range(3):
            for j in range(3):
                if i != j:
                    changes.append(s[i] / s[j])  # (new side i / new side j) / (old i / old j)
        lo, hi = overall_size_range(cfg, m.category)
        overall = np.exp(np.log(size * s).mean())  # the stretch moves it by at most its own geometric mean
        assert lo * np.sqrt(p0) - 1e-9 <= overall <= hi * np.sqrt(p1) + 1e-9
    assert min(changes) >= p0 - 1e-9 and max(changes) <= p1 + 1e-9
    assert min(changes) < 0.85 and max(changes) > 1.18  # and the whole range is used


def test_random_instances_within_ranges(fixture_models):
    cfg = AugmentConfig(resize="range")
    rng = np.random.default_rng(0)
    flips = []
    for k in range(60):
        m = fixture_models[sorted(fixture_models)[k % len(fixture_models)]]
        inst = sample_instance(m, rng, cfg)
        flips.append(inst.flip)
        size = m.bounds()[1] - m.bounds()[0]
        dims = size * np.asarray(inst.scale)
        r = cfg.sizes[m.category]
        for v, (lo, hi) in zip(dims, (r.width, r.height, r.depth)):
            assert lo - 1e-9 <= v <= hi + 1e-9
        for p in inst.parts:
            assert 0.0 <= p.state <= p.state_max
    assert 0.3 < np.mean(flips) < 0.7
