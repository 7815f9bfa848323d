"""``datagen export ditto DATASET --out DIR``: the files Ditto's ``GeoArtDatasetV0`` reads
(UT-Austin-RPL/Ditto, src/datamodules/datasets/geo_art_dataset_v0.py), from a dataset made with
``states: K > 1``.

One ``DIR/<split>/scenes/<scene>_<instance>_<k>-<k+1>.npz`` per instance and pair of
consecutive joint states in which exactly one of its articulated parts moved (Ditto learns one
moving joint a sample; pairs where several moved, and instances without an articulated part,
are skipped and counted). Everything in the world frame (y up, metres):

- ``pc_start``, ``pc_end``: the instance's pixels of every camera's frame at the two states,
  lifted and fused; ``pc_seg_start``, ``pc_seg_end``: 1 on the moving part;
- ``pc_start_end``, ``pc_end_start``: each point carried to the other state (the moving part's
  motion from its two frame.json boxes; the rest stays);
- ``state_start``, ``state_end``, ``screw_axis`` (unit), ``screw_moment`` =
  ``cross(point_on_axis, screw_axis)``, ``joint_type`` (0 revolute, 1 prismatic), ``joint_index``:
  the moving part at ``state_end`` is the part at ``state_start`` rotated by ``state_end -
  state_start`` radians about ``screw_axis`` through ``cross(screw_axis, screw_moment)``
  (right-hand rule), or translated by that many metres along it;
- ``start_p_occ``, ``start_occ_list``: occupancy query points at the start state (every part's
  occupancy.npz samples, posed) and per part whether each lies inside its watertight mesh;
  ``start_occ_list[joint_index]`` is the moving part's.

File names hold no ``syn`` (Ditto's loader would then override ``joint_index``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fileio import atomic_path
from ..io import Dataset, Frame, FramePart, load_occupancy
from ..layout import parse_frame_name

OCC_PER_PART = 10000  # occupancy query points taken from each part's samples


@dataclass
class DittoReport:
    written: list[Path] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)

    def skip(self, why: str) -> None:
        self.skipped[why] = self.skipped.get(why, 0) + 1


def pose(part: FramePart) -> np.ndarray:
    """A part's box pose in its frame's camera frame (4x4)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = part.box.rotation, part.box.center
    return T


def to_world(frame: Frame, pts: np.ndarray) -> np.ndarray:
    W = frame.world_from_camera
    return pts @ W[:3, :3].T + W[:3, 3]


def instance_cloud(frames: list[Frame], inst: int, moving: int) -> tuple[np.ndarray, np.ndarray]:
    """World points of an instance's pixels over frames, and 1 where they are the moving part's."""
    pts, seg = [], []
    for f in frames:
        p, pix = f.lift(mask=f.instance == inst)
        pts.append(to_world(f, p))
        seg.append(f.part[pix[:, 0], pix[:, 1]] == moving)
    return np.concatenate(pts).astype(np.float32), np.concatenate(seg).astype(np.float32)


def carry(points: np.ndarray, moving: np.ndarray, T: np.ndarray) -> np.ndarray:
    out = points.astype(np.float64).copy()
    m = moving > 0
    out[m] = out[m] @ T[:3, :3].T + T[:3, 3]
    return out.astype(np.float32)


def world_motion(a: Frame, b: Frame, pid: int) -> np.ndarray:
    """The world-frame rigid motion of part ``pid`` from frame a's state to frame b's (same camera)."""
    W = a.world_from_camera
    return W @ pose(b.part_by_id(pid)) @ np.linalg.inv(pose(a.part_by_id(pid))) @ np.linalg.inv(W)


def occupancy(ds: Dataset, frame: Frame, parts: list[FramePart]) -> tuple[np.ndarray, np.ndarray]:
    """Query points (world, at the frame's state) and per part whether each is inside it."""
    import trimesh

    posed, meshes = [], []
    for p in parts:
        occ = load_occupancy(ds.part_shape_path(p, "occupancy.npz"))
        pick = np.linspace(0, len(occ.points) - 1, min(OCC_PER_PART, len(occ.points))).astype(int)
        local = occ.points[pick].astype(np.float64) * np.asarray(p.box.size)
        posed.append(to_world(frame, local @ np.asarray(p.box.rotation).T + np.asarray(p.box.center)))
        meshes.append(trimesh.load(ds.part_shape_path(p, "watertight.ply"), force="mesh", process=False))
    P = np.concatenate(posed)
    inside = []
    for p, mesh in zip(parts, meshes):  # each part's normalized space: x_n = (R diag(s))^-1 (X - c)
        cam = (P - frame.world_from_camera[:3, 3]) @ frame.world_from_camera[:3, :3]
        x_n = ((cam - np.asarray(p.box.center)) @ np.asarray(p.box.rotation)) / np.asarray(p.box.size)
        inside.append(mesh.contains(x_n))
    return P.astype(np.float32), np.stack(inside)


def pair_sample(ds: Dataset, start: list[Frame], end: list[Frame], inst: int) -> dict | str:
    """One Ditto sample of an instance between two states (frames by camera), or why there is none."""
    parts = [p for p in start[0].parts if p.instance == inst]
    moved = moved_parts(start[0], end[0], inst)
    if not any(p.joint.type != "fixed" for p in parts):
        return "no articulated part"
    if len(moved) != 1:
        return "no part moved" if not moved else "several joints moved"
    mp = moved[0]
    T = world_motion(start[0], end[0], mp.id)
    pc_start, seg_start = instance_cloud(start, inst, mp.id)
    pc_end, seg_end = instance_cloud(end, inst, mp.id)
    W = start[0].world_from_camera
    axis = W[:3, :3] @ np.asarray(mp.joint.axis)
    origin = W[:3, :3] @ np.asarray(mp.joint.origin) + W[:3, 3]
    p_occ, occ_list = occupancy(ds, start[0], parts)
    return {
        "pc_start": pc_start, "pc_end": pc_end,
        "pc_start_end": carry(pc_start, seg_start, T), "pc_end_start": carry(pc_end, seg_end, np.linalg.inv(T)),
        "pc_seg_start": seg_start, "pc_seg_end": seg_end,
        "state_start": np.float32(mp.joint.state), "state_end": np.float32(end[0].part_by_id(mp.id).joint.state),
        "screw_axis": axis.astype(np.float32), "screw_moment": np.cross(origin, axis).astype(np.float32),
        "joint_type": np.int64(0 if mp.joint.type == "revolute" else 1),
        "joint_index": np.int64(parts.index(mp)),
        "start_p_occ": p_occ, "start_occ_list": occ_list,
    }


def scene_refs(ds: Dataset) -> dict[tuple[str, str], dict[int, list]]:
    """Each (split, scene)'s frame references by joint state, in camera order (the state from the
    frame's folder name, layout.parse_frame_name: nothing is loaded)."""
    out: dict[tuple[str, str], dict[int, list]] = {}
    for ref in ds.frames():
        state = parse_frame_name(ref.frame)[1]
        out.setdefault((ref.split, ref.scene), {}).setdefault(state, []).append(ref)
    return out


def multi_state_scenes(ds: Dataset, data) -> dict[tuple[str, str], dict[int, list]]:
    """``scene_refs``; ValueError where no scene has several joint states."""
    scenes = scene_refs(ds)
    if not any(len(states) > 1 for states in scenes.values()):
        raise ValueError(f"{data}: no scene with several joint states (generate it with states=K, K > 1)")
    return scenes


def load_states(ds: Dataset, states: dict[int, list]) -> dict[int, list[Frame]]:
    """One scene's frames by state (a scene at a time: a dataset's frames never all in memory)."""
    return {k: [ds.load(r) for r in refs] for k, refs in states.items()}


def moved_parts(start: Frame, end: Frame, inst: int) -> list[FramePart]:
    """The instance's articulated parts whose joint state differs between two frames of a camera."""
    return [p for p in start.parts if p.instance == inst and p.joint.type != "fixed"
            and abs(end.part_by_id(p.id).joint.state - p.joint.state) > 1e-9]


def export_ditto(data: str | Path, out: str | Path) -> DittoReport:
    """Every sample of the dataset (module docstring); ValueError where it has no joint states."""
    ds, out = Dataset(data), Path(out)
    rep = DittoReport()
    for (split, scene), refs in sorted(multi_state_scenes(ds, data).items()):
        states = load_states(ds, refs)
        for k in sorted(states)[:-1]:
            start, end = states[k], states.get(k + 1, [])
            if len(start) != len(end):
                rep.skip("state without every camera")
                continue
            for inst in (i.id for i in start[0].instances):
                sample = pair_sample(ds, start, end, inst)
                if isinstance(sample, str):
                    rep.skip(sample)
                    continue
                path = out / split / "scenes" / f"{scene}_{inst}_{k}-{k + 1}.npz"
                path.parent.mkdir(parents=True, exist_ok=True)
                with atomic_path(path) as tmp, open(tmp, "wb") as fh:
                    np.savez_compressed(fh, **sample)
                rep.written.append(path)
    return rep
