"""Measure the watertight methods against each other on real and procedural parts.

For each part (in normalized part space, diagonal sqrt(3)): is the result a closed
volume, its Chamfer distance to the original surface (mean of both directions, in % of
the diagonal; once against the surface visible from outside, once against all of it),
how much of the visible original surface lies within 1% of the unit box of the result
(thin parts that a method drops pull this down), face count, and seconds for the
watertight step and for watertight + decimation to the part's share of 10k faces.
"""
from __future__ import annotations

import time

import numpy as np
import trimesh

from ..mesh import ray_intersector

from .occupancy import decimate
from .watertight import ShapeError, is_closed_volume, make_watertight

DIAG = np.sqrt(3.0)


def surface_distance(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 10000, seed: int = 0):
    """Exact point-to-surface distances: samples of a to b, and samples of b to a."""
    pa, _ = trimesh.sample.sample_surface(a, n, seed=seed)
    pb, _ = trimesh.sample.sample_surface(b, n, seed=seed + 1)
    d_ab = trimesh.proximity.closest_point(b, pa)[1]
    d_ba = trimesh.proximity.closest_point(a, pb)[1]
    return d_ab, d_ba


def visible_points(mesh: trimesh.Trimesh, n: int = 10000, views: int = 48, seed: int = 0) -> np.ndarray:
    """Surface samples that can see out of the mesh's bounding box along some direction.

    A watertight mesh cannot keep surfaces sealed inside a closed cavity, so Chamfer
    distances are measured on what is visible from outside, as the Occupancy Networks
    procedure (which fuses depth maps) sees it.
    """
    pts, fidx = trimesh.sample.sample_surface(mesh, n, seed=seed)
    ray = ray_intersector(mesh)
    k = np.arange(views) + 0.5
    phi, theta = np.arccos(1 - 2 * k / views), np.pi * (1 + 5 ** 0.5) * k
    dirs = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    seen = np.zeros(len(pts), dtype=bool)
    for d in dirs:
        todo = ~seen
        o = pts[todo] + d * 1e-4
        hit = ray.intersects_any(o, np.broadcast_to(d, o.shape).copy())
        seen[np.flatnonzero(todo)[~hit]] = True
    return pts[seen]


def measure(pieces: list[trimesh.Trimesh], method: str, res: int, faces: int, where: str, **kwargs) -> dict:
    whole = trimesh.util.concatenate(pieces)
    t = time.perf_counter()
    try:
        w = make_watertight(pieces, method, res, 0.05, where, **kwargs)
    except (ShapeError, Exception) as e:
        return {"method": method, "error": f"{e.__class__.__name__}: {e}"}
    t_wt = time.perf_counter() - t
    try:
        d = decimate(w, faces, where)
    except ShapeError:
        d = w
    t_all = time.perf_counter() - t
    d_ab, d_ba = surface_distance(whole, d)
    vis = visible_points(whole)
    d_vis = trimesh.proximity.closest_point(d, vis)[1]
    return {
        "method": method,
        "closed": is_closed_volume(d),
        "chamfer_pct": float((d_vis.mean() + d_ba.mean()) / 2 / DIAG * 100),
        "chamfer_all_pct": float((d_ab.mean() + d_ba.mean()) / 2 / DIAG * 100),
        "recall_1pct": float((d_vis < 0.01).mean()),
        "faces": int(len(d.faces)),
        "seconds_watertight": t_wt,
        "seconds_total": t_all,
    }


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for m in sorted({r["method"] for r in rows}):
        rs = [r for r in rows if r["method"] == m]
        ok = [r for r in rs if "error" not in r]
        out.append({
            "method": m,
            "parts": len(rs),
            "failed": len(rs) - len(ok),
            "closed_pct": 100 * np.mean([r["closed"] for r in ok]) if ok else 0.0,
            "chamfer_pct_mean": float(np.mean([r["chamfer_pct"] for r in ok])) if ok else float("nan"),
            "chamfer_pct_max": float(np.max([r["chamfer_pct"] for r in ok])) if ok else float("nan"),
            "chamfer_all_pct_mean": float(np.mean([r["chamfer_all_pct"] for r in ok])) if ok else float("nan"),
            "recall_min": float(np.min([r["recall_1pct"] for r in ok])) if ok else float("nan"),
            "seconds_mean": float(np.mean([r["seconds_total"] for r in ok])) if ok else float("nan"),
            "seconds_max": float(np.max([r["seconds_total"] for r in ok])) if ok else float("nan"),
        })
    return out


def markdown_table(summary: list[dict]) -> str:
    head = ("| method | parts | failed | closed volume | Chamfer, visible surface: mean (% diag) | max | "
            "Chamfer, all surface: mean | min recall@1% | s/part mean | s/part max |\n")
    head += "|---|---|---|---|---|---|---|---|---|---|\n"
    for s in summary:
        head += (f"| {s['method']} | {s['parts']} | {s['failed']} | {s['closed_pct']:.0f}% | {s['chamfer_pct_mean']:.3f} | "
                 f"{s['chamfer_pct_max']:.3f} | {s['chamfer_all_pct_mean']:.3f} | {s['recall_min']:.3f} | {s['seconds_mean']:.2f} | {s['seconds_max']:.2f} |\n")
    return head
