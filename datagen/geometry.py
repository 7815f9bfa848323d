"""Plain functions on plain arrays: rigid transforms, rotations, boxes.

Every stage uses these so that one convention holds everywhere: 4x4 homogeneous
matrices named ``a_from_b`` map coordinates in frame ``b`` to frame ``a``.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# OpenCV camera (x right, y down, z forward) from Blender/OpenGL camera (x right, y up, z back).
CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])
# Blender's z-up world (and PARIS's) from ours (y up): x stays, our -z is its y, our y its z.
BLENDER_FROM_WORLD = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


def rigid(rotation: np.ndarray | None = None, translation=None) -> np.ndarray:
    """4x4 matrix from a 3x3 rotation (or any linear map) and a translation."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    if translation is not None:
        T[:3, 3] = translation
    return T


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def normalize(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(n < eps):
        raise ValueError(f"cannot normalize a zero-length vector {v.tolist()}")
    return v / n


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix for a right-handed rotation by ``angle`` about ``axis``."""
    return Rotation.from_rotvec(normalize(axis) * float(angle)).as_matrix()


def rot_x(angle: float) -> np.ndarray:
    return axis_angle(np.array([1.0, 0, 0]), angle)


def rot_y(angle: float) -> np.ndarray:
    return axis_angle(np.array([0, 1.0, 0]), angle)


def rot_z(angle: float) -> np.ndarray:
    return axis_angle(np.array([0, 0, 1.0]), angle)


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z: R = Rz(yaw) Ry(pitch) Rx(roll))."""
    return Rotation.from_euler("xyz", np.asarray(rpy, dtype=np.float64)).as_matrix()


def quat_wxyz_to_matrix(q) -> np.ndarray:
    """A (w, x, y, z) quaternion, as SAPIEN gives it, to a rotation matrix."""
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True).as_matrix()


def joint_motion(joint_type: str, axis, origin, state: float) -> np.ndarray:
    """The rigid motion of a part whose joint has moved by ``state`` from closed.

    Revolute: rotation by ``state`` radians about the line through ``origin`` along
    ``axis``. Prismatic: translation by ``state`` metres along ``axis``. Fixed: identity.
    """
    if joint_type == "revolute":
        R = axis_angle(axis, state)
        o = np.asarray(origin, dtype=np.float64)
        return rigid(R, o - R @ o)
    if joint_type == "prismatic":
        return rigid(None, normalize(axis) * state)
    return np.eye(4)


def is_rotation(R: np.ndarray, tol: float = 1e-4) -> bool:
    R = np.asarray(R, dtype=np.float64)
    return R.shape == (3, 3) and np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol


def points_in_box(points, center, rotation, size, tol: float = 0.0) -> np.ndarray:
    local = (np.asarray(points) - np.asarray(center)) @ np.asarray(rotation)
    return np.all(np.abs(local) <= np.asarray(size) / 2 + tol, axis=-1)


def foot_on_line(point, line_point, line_dir) -> np.ndarray:
    """Foot of the perpendicular from ``point`` onto a line."""
    d = normalize(line_dir)
    p = np.asarray(point, dtype=np.float64)
    q = np.asarray(line_point, dtype=np.float64)
    return q + np.dot(p - q, d) * d


def look_at(eye, target, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """world_from_camera for an OpenCV camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = normalize(np.asarray(target, dtype=np.float64) - eye)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x = normalize(x)
    y = np.cross(z, x)
    return rigid(np.stack([x, y, z], axis=1), eye)


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """Pinhole K with square pixels, OpenCV's pixel convention: integer coordinates are pixel
    centres, so the image spans [-0.5, W - 0.5] and a centred camera has c = ((W-1)/2, (H-1)/2)."""
    fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return np.array([[fx, 0.0, (width - 1) / 2.0], [0.0, fx, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def project(K: np.ndarray, pts: np.ndarray, min_z: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N x 2, OpenCV: integer coordinates are pixel centres) of camera-frame
    points, and a mask of the points in front of the camera (z > ``min_z``)."""
    pts = np.asarray(pts, dtype=np.float64)
    z = pts[:, 2]
    front = z > min_z
    uv = (pts @ np.asarray(K).T)[:, :2] / np.where(front, z, 1.0)[:, None]
    return uv, front


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Lift a z-depth map (HxW) to camera-frame points (HxWx3) at pixel centres (u, v integers)."""
    H, W = depth.shape
    U, V = np.meshgrid(np.arange(W), np.arange(H))
    x = (U - K[0, 2]) / K[0, 0] * depth
    y = (V - K[1, 2]) / K[1, 1] * depth
    return np.stack([x, y, depth], axis=-1)


def depth_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit surface normals (HxWx3, camera frame) of a z-depth map: the cross product of its lifted
    grid's differences along x and y, turned to the camera. Each difference goes to the neighbour
    nearer in depth, forward or backward, so a pixel beside a depth edge takes its own surface's
    normal, not one across the edge (on a plane both give the same). 0 on the image border, where
    the pixel has no depth, and where neither neighbour of an axis has."""
    P = backproject(depth, K)
    z = np.where(depth > 0, depth, np.inf)
    c, zc = P[1:-1, 1:-1], z[1:-1, 1:-1]

    def nearer(ahead: tuple, behind: tuple):
        """The difference towards the nearer-in-depth neighbour, and where one has depth."""
        jump_ahead, jump_behind = np.abs(z[ahead] - zc), np.abs(zc - z[behind])
        d = np.where((jump_ahead <= jump_behind)[..., None], P[ahead] - c, c - P[behind])
        return d, np.isfinite(np.minimum(jump_ahead, jump_behind))

    with np.errstate(invalid="ignore"):  # inf - inf where the pixel and its neighbour have no depth
        dx, okx = nearer((slice(1, -1), slice(2, None)), (slice(1, -1), slice(None, -2)))
        dy, oky = nearer((slice(2, None), slice(1, -1)), (slice(None, -2), slice(1, -1)))
    n = np.cross(dx, dy)
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    n = np.where(((n * c).sum(-1) > 0)[..., None], -n, n)
    ok = (depth[1:-1, 1:-1] > 0) & okx & oky
    out = np.zeros(depth.shape + (3,))
    out[1:-1, 1:-1] = np.where(ok[..., None], n, 0.0)
    return out
