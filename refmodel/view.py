"""``refmodel view PRED --data DATASET``: predictions beside the ground truth as a Rerun recording
(rerun-sdk), one step of the ``frame`` timeline per frame of the split, in the world frame:
``world/camera`` (pose, pinhole, ``rgb``), ``world/points`` (the frame's cloud), and under
``world/gt`` and ``world/pred`` the part ``boxes``, joint ``axes`` and posed ``meshes``, coloured
by instance (predicted boxes labelled by category and score).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .predictions import PREDICTION_FILE, PredictionError, frame_key, read_prediction

PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
                    [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212]], np.uint8)


def rerun_sdk():
    try:
        import rerun as rr
    except ImportError:
        raise PredictionError("refmodel view needs rerun-sdk: pip install 'rerun-sdk[numpy1]' (or the project's "
                              "'view' extra)") from None
    return rr


def _parts_of(frame) -> list[dict]:
    """The ground truth's parts in the predictions' terms (camera frame)."""
    return [{"center": p.box.center, "rotation": p.box.rotation, "size": p.box.size, "instance": p.instance,
             "axis": p.joint.axis, "origin": p.joint.origin, "moving": p.joint.type != "fixed", "label": p.name}
            for p in frame.parts]


def _log_parts(rec, root: str, parts: list[dict], world: np.ndarray, meshes: list[Path | None]) -> None:
    import trimesh
    from scipy.spatial.transform import Rotation

    rr = rerun_sdk()
    R, t = world[:3, :3], world[:3, 3]
    cols = [PALETTE[(int(p["instance"]) - 1) % len(PALETTE)] for p in parts]
    rec.log(f"{root}/boxes", rr.Boxes3D(centers=[R @ p["center"] + t for p in parts],
                                        half_sizes=[p["size"] / 2 for p in parts],
                                        quaternions=[Rotation.from_matrix(R @ p["rotation"]).as_quat() for p in parts],
                                        colors=cols, labels=[p["label"] for p in parts]))
    moving = [(p, c) for p, c in zip(parts, cols) if p["moving"]]
    rec.log(f"{root}/axes", rr.Arrows3D(origins=[R @ p["origin"] + t for p, _ in moving],
                                        vectors=[R @ p["axis"] * 0.3 for p, _ in moving], colors=[c for _, c in moving]))
    rec.log(f"{root}/meshes", rr.Clear(recursive=True))
    for k, (p, c, mesh) in enumerate(zip(parts, cols, meshes)):
        if mesh is None or not Path(mesh).is_file():
            continue
        m = trimesh.load(mesh, force="mesh", process=False)
        v = ((m.vertices * p["size"]) @ p["rotation"].T + p["center"]) @ R.T + t
        rec.log(f"{root}/meshes/{k}", rr.Mesh3D(vertex_positions=v, triangle_indices=m.faces, albedo_factor=c))


def write_recording(pred: str | Path, data: str | Path, out: str | Path, split: str = "test",
                    frames: int | None = None) -> int:
    """The recording of the split's predicted frames (the first ``frames``); how many it holds."""
    from .frames import DataError, open_split

    rr = rerun_sdk()
    pred, out = Path(pred), Path(out)
    if not pred.is_dir() or not any(pred.rglob(PREDICTION_FILE)):
        raise PredictionError(f"{pred}: not a predictions folder (no {PREDICTION_FILE}; refmodel predict --out)")
    ds, refs = open_split(data, split, frames)
    if out.is_dir():  # the finished recording could not replace it, and its temporary file was left behind
        raise DataError(f"--out {out}: a folder; give the recording's file name (pred.rrd)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    rec = rr.RecordingStream("refmodel", recording_id=f"refmodel-view-{pred.name}")
    rec.save(tmp)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    try:
        for k, ref in enumerate(refs):
            key = frame_key(ref)
            parts = read_prediction(pred / key / PREDICTION_FILE, key).parts
            frame = ds.load(ref)
            T = frame.world_from_camera
            rec.set_time("frame", sequence=k)
            rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            rec.log("world/camera", rr.Pinhole(image_from_camera=frame.K, width=frame.depth.shape[1],
                                               height=frame.depth.shape[0], camera_xyz=rr.ViewCoordinates.RDF))
            rec.log("world/camera/rgb", rr.Image(frame.rgb))
            pts, pix = frame.lift()
            rec.log("world/points", rr.Points3D(pts @ T[:3, :3].T + T[:3, 3], colors=frame.rgb[pix[:, 0], pix[:, 1]],
                                                radii=0.004))
            _log_parts(rec, "world/gt", _parts_of(frame), T, [ds.part_shape_path(p, "watertight.ply")
                                                            for p in frame.parts])
            shown = [dict(p, moving=p["type"] != 0, label=f"{p['category']} {p['score']:.2f}") for p in parts]
            _log_parts(rec, "world/pred", shown, T, [p["mesh_path"] for p in parts])
    except PredictionError:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    rec.flush()
    rec.disconnect()
    tmp.replace(out)
    return len(refs)
