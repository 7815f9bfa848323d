"""Watertight part meshes in normalized part space, by several methods.

All functions take a part surface already mapped to normalized part space
(``x_n = diag(s)^-1 (x - c)``, the part filling [-0.5, 0.5]^3) and return a closed,
consistently oriented trimesh in the same space.

- ``flood_fill``: rasterise the surface into a voxel shell, fill everything the outside
  cannot reach, marching cubes. Robust to triangle soups and cracks narrower than a
  voxel; thin parts survive as at least one voxel of thickness.
- ``union``: when every connected component is already a closed volume (the procedural
  solids), their exact boolean union (manifold3d). No discretisation error at all.
- ``auto``: ``union`` where it applies, else ``alpha_wrap``. The default; docs/SHAPES.md
  has the measurements behind that choice.
- ``tsdf``: the Occupancy Networks procedure (depth maps from views on a sphere, shifted
  by 1.5 voxels and eroded, TSDF fusion, marching cubes).
- ``alpha_wrap``: CGAL alpha wrapping through pymeshlab: shrink-wraps the surface from the
  outside, sealing gaps narrower than alpha, staying ``offset`` off the surface.
- ``mesh2sdf``: mesh2sdf with ``fix=True`` (keeps only the largest component).
"""
from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage

from ..mesh import ray_intersector
from ..native import prefer_blender_libraries


class ShapeError(ValueError):
    """A part cannot give a watertight mesh; the message names the part and why."""


def check_input(mesh: trimesh.Trimesh, where: str) -> None:
    if mesh is None or len(mesh.faces) == 0:
        raise ShapeError(f"{where}: part mesh is empty")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ShapeError(f"{where}: part mesh has non-finite vertices")
    ext = mesh.vertices.max(0) - mesh.vertices.min(0)
    if np.any(ext < 1e-6):
        raise ShapeError(f"{where}: part mesh is flat (extent {np.round(ext, 8).tolist()})")
    if mesh.area <= 1e-12:
        raise ShapeError(f"{where}: part mesh has zero area")


def _grid(res: int, pad: float):
    lo = -0.5 - pad
    pitch = (1.0 + 2 * pad) / res
    return lo, pitch


def _mc(volume: np.ndarray, lo: float, pitch: float, level: float = 0.5) -> trimesh.Trimesh:
    from skimage.measure import marching_cubes

    padded = np.pad(volume.astype(np.float32), 1)
    verts, faces, _, _ = marching_cubes(padded, level=level, spacing=(pitch, pitch, pitch))
    verts = verts + (lo - pitch)
    m = trimesh.Trimesh(verts, faces[:, ::-1], process=False)
    if m.volume < 0:
        m.invert()
    return m


def surface_points(mesh: trimesh.Trimesh, spacing: float) -> np.ndarray:
    """Points covering every triangle, no two neighbours farther apart than ``spacing``.

    Each edge is sampled at ``spacing``; the interior in rows parallel to the longest
    edge, one row per ``spacing`` of height, so the count grows with area, not with the
    square of the longest edge (slivers stay cheap).
    """
    tri = mesh.vertices[mesh.faces]
    e = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], 1)
    elen = np.linalg.norm(e, axis=2)
    out = [mesh.vertices]
    n_e = np.maximum(1, np.ceil(elen / spacing).astype(np.int64)).ravel()
    starts = tri.reshape(-1, 3)
    dirs = e.reshape(-1, 3)
    rep = np.repeat(np.arange(len(n_e)), n_e + 1)
    step = np.arange(len(rep)) - np.repeat(np.cumsum(n_e + 1) - (n_e + 1), n_e + 1)
    out.append(starts[rep] + (step / n_e[rep])[:, None] * dirs[rep])
    # rows: longest edge AB, opposite vertex C
    longest = np.argmax(elen, axis=1)
    ar = np.arange(len(tri))
    A = tri[ar, longest]
    B = tri[ar, (longest + 1) % 3]
    C = tri[ar, (longest + 2) % 3]
    L = elen[ar, longest]
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A), axis=1)
    H = 2 * area / np.maximum(L, 1e-12)
    n1 = np.maximum(1, np.ceil(L / spacing).astype(np.int64))
    n2 = np.ceil(H / spacing).astype(np.int64)
    fat = n2 >= 2
    A, B, C, n1, n2 = A[fat], B[fat], C[fat], n1[fat], n2[fat]
    cnt = (n1 + 1) * (n2 + 1)
    rep = np.repeat(np.arange(len(cnt)), cnt)
    q = np.arange(len(rep)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    i = q % (n1[rep] + 1)
    j = q // (n1[rep] + 1)
    u = (i / n1[rep])[:, None]
    v = (j / n2[rep])[:, None]
    out.append(A[rep] + v * (C[rep] - A[rep]) + u * (1 - v) * (B[rep] - A[rep]))
    return np.concatenate(out)


def surface_voxels(mesh: trimesh.Trimesh, res: int, pad: float) -> np.ndarray:
    """Boolean grid of voxels the surface passes through (a 26-connected shell)."""
    lo, pitch = _grid(res, pad)
    grid = np.zeros((res, res, res), dtype=bool)
    # lattice points at most half a voxel apart: consecutive points land in 26-adjacent voxels
    for chunk in np.array_split(np.arange(len(mesh.faces)), max(1, len(mesh.faces) // 20000)):
        sub = trimesh.Trimesh(mesh.vertices, mesh.faces[chunk], process=False)
        pts = surface_points(sub, pitch * 0.5)
        idx = np.floor((pts - lo) / pitch).astype(np.int64)
        idx = idx[np.all((idx >= 0) & (idx < res), axis=1)]
        grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return grid


def flood_fill(mesh: trimesh.Trimesh, res: int = 128, pad: float = 0.05, thicken: bool = False) -> trimesh.Trimesh:
    """``thicken`` grows structures thinner than about two voxels by one voxel, so that
    quadric decimation can collapse their two sides without making them touch."""
    lo, pitch = _grid(res, pad)
    shell = surface_voxels(mesh, res, pad)
    solid = ndimage.binary_fill_holes(shell)
    if thicken:
        thick = ndimage.binary_opening(solid)
        solid = thick | ndimage.binary_dilation(solid & ~thick)
    return _mc(solid, lo, pitch)


def closed_pieces(pieces: list[trimesh.Trimesh]) -> list[trimesh.Trimesh] | None:
    """The pieces as closed volumes (vertices merged), or None if any piece is open."""
    out = []
    for p in pieces:
        m = trimesh.Trimesh(p.vertices, p.faces, process=False)
        m.merge_vertices()
        if not m.is_volume:
            return None
        out.append(m)
    return out or None


def union(pieces: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    closed = closed_pieces(pieces)
    if closed is None:
        raise ShapeError("union: not every piece of the part is a closed volume")
    out = trimesh.boolean.union(closed, engine="manifold") if len(closed) > 1 else closed[0]
    out = trimesh.Trimesh(out.vertices, out.faces, process=True)
    if out.volume < 0:
        out.invert()
    return out


def auto(pieces: list[trimesh.Trimesh], alpha: float = 2.0, offset: float = 0.1) -> trimesh.Trimesh:
    if closed_pieces(pieces) is not None:
        out = union(pieces)
        if is_closed_volume(out):  # solids touching only along an edge union to a non-manifold edge
            return out
    return alpha_wrap(trimesh.util.concatenate(pieces), alpha, offset)


def _fibonacci(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    theta = np.pi * (1 + 5 ** 0.5) * k
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


def tsdf(mesh: trimesh.Trimesh, res: int = 128, pad: float = 0.05, views: int = 100, image: int = 256) -> trimesh.Trimesh:
    """Occupancy Networks' fusion, with its 1.5-voxel depth shift and 3x3 erosion."""
    lo, pitch = _grid(res, pad)
    ray = ray_intersector(mesh)
    c = lo + pitch * (np.arange(res) + 0.5)
    X = np.stack(np.meshgrid(c, c, c, indexing="ij"), -1).reshape(-1, 3)
    trunc = 10 * pitch
    acc = np.zeros(len(X))
    wsum = np.zeros(len(X))
    outside = np.zeros(len(X), dtype=bool)
    dist = 2.0
    f = image / 2 / np.tan(np.radians(20))  # the padded cube fits a 40 degree view at distance 2
    uu = (np.arange(image) + 0.5 - image / 2) / f
    U, V = np.meshgrid(uu, uu)
    for d in _fibonacci(views):
        eye = d * dist
        z = -d
        x = np.cross(z, [0, 0, 1.0] if abs(z[2]) < 0.9 else [0, 1.0, 0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z], 1)
        dirs = np.stack([U, V, np.ones_like(U)], -1).reshape(-1, 3) @ R.T
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        tri, ridx, loc = ray.intersects_id(np.broadcast_to(eye, dirs.shape).copy(), dirs, multiple_hits=False,
                                           return_locations=True)
        depth = np.full(len(dirs), np.inf)
        depth[ridx] = (loc - eye) @ z
        depth = depth.reshape(image, image) - 1.5 * pitch
        depth = ndimage.grey_erosion(np.where(np.isfinite(depth), depth, 1e9), size=(3, 3))
        cam = (X - eye) @ R
        u = np.floor(cam[:, 0] / cam[:, 2] * f + image / 2).astype(int)
        v = np.floor(cam[:, 1] / cam[:, 2] * f + image / 2).astype(int)
        ok = (u >= 0) & (u < image) & (v >= 0) & (v < image)
        dm = np.full(len(X), 1e9)
        dm[ok] = depth[v[ok], u[ok]]
        sdf = dm - cam[:, 2]
        miss = dm > 1e8
        outside |= miss
        valid = ~miss & (sdf > -trunc)
        acc[valid] += np.clip(sdf[valid], -trunc, trunc)
        wsum[valid] += 1
    field = np.where(wsum > 0, acc / np.maximum(wsum, 1), trunc)
    field[outside] = np.maximum(field[outside], pitch)
    occ = (field < 0).reshape(res, res, res)
    return _mc(occ, lo, pitch)


def alpha_wrap(mesh: trimesh.Trimesh, alpha: float = 2.0, offset: float = 0.1) -> trimesh.Trimesh:
    """alpha (the largest gap that gets sealed) and offset (how far the wrap stays off the
    surface) in percent of the bounding-box diagonal."""
    prefer_blender_libraries()
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
    ms.generate_alpha_wrap(alpha=pymeshlab.PercentageValue(alpha), offset=pymeshlab.PercentageValue(offset))
    m = ms.current_mesh()
    out = trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=True)
    if out.volume < 0:
        out.invert()
    return out


def mesh2sdf_fix(mesh: trimesh.Trimesh, res: int = 128, pad: float = 0.05) -> trimesh.Trimesh:
    import mesh2sdf

    s = 1.0 / (0.5 + pad)
    _, m = mesh2sdf.compute(mesh.vertices * s, mesh.faces, size=res, fix=True, level=2 / res, return_mesh=True)
    out = trimesh.Trimesh(m.vertices / s, m.faces, process=True)
    if out.volume < 0:
        out.invert()
    return out


def make_watertight(pieces: list[trimesh.Trimesh] | trimesh.Trimesh, method: str = "auto", res: int = 128,
                    pad: float = 0.05, where: str = "part", *, thicken: bool = False, alpha: float = 2.0,
                    offset: float = 0.1, image: int = 256) -> trimesh.Trimesh:
    """A closed volume from a part's pieces (meshes in normalized part space); ``image`` is
    the depth-map size of ``tsdf``."""
    if isinstance(pieces, trimesh.Trimesh):
        pieces = [pieces]
    if not pieces:
        raise ShapeError(f"{where}: part mesh is empty")
    whole = trimesh.util.concatenate(pieces) if len(pieces) > 1 else pieces[0]
    check_input(whole, where)
    if method == "auto":
        out = auto(pieces, alpha, offset)
    elif method == "union":
        out = union(pieces)
    elif method == "alpha_wrap":
        out = alpha_wrap(whole, alpha, offset)
    elif method == "flood_fill":
        out = flood_fill(whole, res, pad, thicken)
    elif method == "tsdf":
        out = tsdf(whole, res, pad, image=image)
    elif method == "mesh2sdf":
        out = mesh2sdf_fix(whole, res, pad)
    else:
        raise ValueError(f"unknown watertight method {method!r}")
    if len(out.faces) == 0:
        raise ShapeError(f"{where}: {method} produced an empty mesh")
    return out


def is_closed_volume(m: trimesh.Trimesh) -> bool:
    return bool(m.is_watertight and m.is_winding_consistent and m.is_volume)
