"""geometry.py and seeding.py, which every stage relies on, against facts computed by hand."""
import numpy as np
import pytest

from datagen import geometry as g
from datagen import seeding
from datagen.io import box_corners


def test_rotations_are_right_handed_and_proper():
    assert np.allclose(g.rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(g.rot_x(np.pi / 2) @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(g.rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0])
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis, angle = rng.normal(size=3), rng.uniform(-4, 4)
        R = g.axis_angle(axis, angle)
        assert g.is_rotation(R) and np.allclose(R @ axis, axis)
        u = np.cross(axis, rng.normal(size=3))  # a vector normal to the axis turns by the angle
        cos = (R @ u) @ u / (u @ u)
        assert cos == pytest.approx(np.cos(angle))
        assert np.cross(u, R @ u) @ axis * np.sin(angle) >= 0  # counter-clockwise seen from the axis tip
    assert not g.is_rotation(np.diag([1.0, 1.0, -1.0]))


def test_urdf_rpy_and_sapien_quaternions():
    r, p, y = 0.3, -0.7, 1.1
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    assert np.allclose(g.rpy_matrix((r, p, y)), Rz @ Ry @ Rx)  # URDF: fixed axes x, then y, then z
    h = np.sqrt(0.5)
    assert np.allclose(g.quat_wxyz_to_matrix([h, 0, 0, h]), g.rot_z(np.pi / 2))  # (w, x, y, z), w first
    assert np.allclose(g.quat_wxyz_to_matrix([2.0, 0, 0, 0]), np.eye(3))  # unnormalized input is normalized


def test_rigid_transforms_and_joint_motion():
    T = g.rigid(g.rot_z(0.5), [1.0, 2.0, 3.0])
    pts = np.random.default_rng(1).normal(size=(10, 3))
    assert np.allclose(g.transform_points(np.linalg.inv(T), g.transform_points(T, pts)), pts)
    axis, origin = np.array([0.0, 1.0, 0.0]), np.array([0.5, 0.0, -0.2])
    M = g.joint_motion("revolute", axis, origin, np.pi / 2)
    assert np.allclose(g.transform_points(M, [origin + 3 * axis])[0], origin + 3 * axis)  # the hinge stays
    assert np.allclose(g.transform_points(M, [origin + [1.0, 0, 0]])[0], origin + [0, 0, -1.0])
    assert np.allclose(g.joint_motion("prismatic", [0, 0, 2.0], origin, 0.3)[:3, 3], [0, 0, 0.3])
    assert np.allclose(g.joint_motion("fixed", axis, origin, 1.0), np.eye(4))


def test_boxes_lines_and_cameras():
    R, c, s = g.rot_y(0.3), np.array([1.0, 0.5, -2.0]), np.array([0.4, 1.0, 0.2])
    corners = box_corners(c, R, s)
    assert corners.shape == (8, 3) and np.allclose(corners.mean(0), c)
    assert np.allclose((corners[7] - corners[0]) @ R, s)  # corner order is binary xyz: 0 is (-,-,-), 7 (+,+,+)
    assert g.points_in_box(corners * 0.999 + c * 0.001, c, R, s).all()
    assert not g.points_in_box([c + R @ [0.21, 0, 0]], c, R, s).any()
    assert g.points_in_box([c + R @ [0.21, 0, 0]], c, R, s, tol=0.02).all()
    assert np.allclose(g.foot_on_line([1.0, 5.0, 0.0], [0, 0, 0], [0, 2.0, 0]), [0, 5.0, 0])
    T = g.look_at([0.0, 2.0, 3.0], [0.0, 0.5, 0.0])
    assert g.is_rotation(T[:3, :3])
    assert np.allclose(T[:3, 2], g.normalize(np.array([0.0, -1.5, -3.0])))  # z looks at the target
    assert T[1, 1] < 0  # image y points down in the y-up world
    with pytest.raises(ValueError):
        g.look_at([0, 2.0, 0], [0, 0, 0])  # straight down: no horizon to fix the roll
    with pytest.raises(ValueError):
        g.normalize(np.zeros(3))


def test_intrinsics_follow_opencv_and_project_inverts_backproject():
    W, H, hfov = 64, 36, 90.0
    K = g.intrinsics(W, H, hfov)
    assert K[0, 2] == (W - 1) / 2 and K[1, 2] == (H - 1) / 2 and K[0, 0] == K[1, 1]
    # the image's left edge (u = -0.5) is hfov/2 off the axis
    uv, front = g.project(K, np.array([[-np.tan(np.radians(hfov / 2)), 0.0, 1.0]]))
    assert front.all() and uv[0, 0] == pytest.approx(-0.5)
    depth = np.random.default_rng(2).uniform(0.5, 4.0, (H, W))
    pts = g.backproject(depth, K)
    uv, front = g.project(K, pts.reshape(-1, 3))
    V, U = np.mgrid[0:H, 0:W]
    assert front.all() and np.allclose(uv, np.stack([U.ravel(), V.ravel()], 1))
    assert not g.project(K, np.array([[0, 0, -1.0]]))[1].any()


def test_seeded_streams_are_keyed_not_ordered():
    assert seeding.stable_int("scene") == seeding.stable_int("scene") != seeding.stable_int("scenes")
    # sha256("abc") begins ba 78 16 bf (FIPS 180-2 test vector): its first 4 bytes, little-endian
    assert seeding.stable_int("abc") == 0xBF1678BA
    a = seeding.scene_rng(7, "trainval", 3, 0, "camera").random(4)
    seeding.scene_rng(7, "trainval", 9, 0, "camera").random(100)  # drawing elsewhere first changes nothing
    assert np.array_equal(a, seeding.scene_rng(7, "trainval", 3, 0, "camera").random(4))
    others = [seeding.scene_rng(8, "trainval", 3, 0, "camera"), seeding.scene_rng(7, "test", 3, 0, "camera"),
              seeding.scene_rng(7, "trainval", 4, 0, "camera"), seeding.scene_rng(7, "trainval", 3, 1, "camera"),
              seeding.scene_rng(7, "trainval", 3, 0, "scene")]
    for r in others:  # every key of the stream matters
        assert not np.array_equal(a, r.random(4))
    seeds = {seeding.frame_seed(0, "trainval", i, f) for i in range(50) for f in range(10)}
    assert len(seeds) == 500 and all(0 <= s < 2**31 for s in seeds)
    assert seeding.frame_seed(0, "test", 1, 2) == seeding.frame_seed(0, "test", 1, 2)


def _plane_depth(K, normal, offset, shape):
    """The z-depth of the plane normal . X = offset seen through K (each pixel's ray meets it)."""
    H, W = shape
    U, V = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([(U - K[0, 2]) / K[0, 0], (V - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    return offset / (rays @ normal)


def test_depth_normals_beside_a_depth_edge_are_their_own_surfaces():
    """Two planes of other normals, one behind the other, a hole in the near one: every pixel with
    depth (the image border aside) gets its plane's normal, the pixels along the step and around
    the hole included (a central difference there mixes the two surfaces)."""
    K = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    near_n, far_n = g.normalize(np.array([0.2, -0.1, -1.0])), g.normalize(np.array([-0.3, 0.2, -1.0]))
    near, far = _plane_depth(K, near_n, -2.0, (48, 64)), _plane_depth(K, far_n, -3.5, (48, 64))
    depth = np.where(np.arange(64)[None, :] < 30, near, far)
    depth[10:14, 8:12] = 0  # a hole
    n = g.depth_normals(depth, K)
    inner = np.zeros(depth.shape, bool)
    inner[1:-1, 1:-1] = True
    for where, want in ((inner & (depth > 0) & (np.arange(64)[None, :] < 30), near_n),
                        (inner & (np.arange(64)[None, :] >= 30), far_n)):
        assert np.allclose(n[where], want, atol=1e-6), np.abs(n[where] - want).max()
    assert not n[depth == 0].any() and not n[0].any() and not n[:, -1].any()
