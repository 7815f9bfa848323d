"""``datagen view``: a dataset's frames as a Rerun recording (rerun-sdk), one step of the ``frame``
timeline each, in the world frame (y up):

- ``world/camera``: the camera pose and pinhole (OpenCV axes), with its ``rgb``, ``depth`` and the
  ``instance`` and ``part`` masks as segmentation images labelled by category and part name;
- ``world/points``: the frame's cloud in its colours; ``world/boxes``: the part boxes and
  ``world/joints``: the joint axes (revolute and prismatic), both coloured by instance;
- ``world/meshes/<part id>``: each part's watertight mesh, posed by its box.

A frame's meshes replace the previous frame's (the entity is cleared first).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import Dataset, Frame, is_dataset

PALETTE = np.array([[230, 25, 75], [60, 180, 75], [255, 225, 25], [0, 130, 200], [245, 130, 48], [145, 30, 180],
                    [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 212]], np.uint8)
AXIS_LENGTH = 0.3  # metres: how long a joint axis is drawn


class ViewError(ValueError):
    """A folder, split or scene the viewer cannot show: its message is the one line to print."""


def rerun_sdk():
    try:
        import rerun as rr
    except ImportError:
        raise ViewError("datagen view needs rerun-sdk: pip install 'rerun-sdk[numpy1]' (or the project's "
                        "'view' extra)") from None
    return rr


def select_frames(ds: Dataset, split: str | None, scene: int | None) -> list:
    """The frames to show: every frame of the dataset, of a split, or of one scene (its index)."""
    refs = ds.frames(split) if split else ds.frames()
    if scene is not None:
        scenes = sorted({r.scene for r in refs})
        name = f"{scene:06d}"
        if name not in scenes:
            raise ViewError(f"{ds.root}: no scene {scene} in {split or 'the dataset'} (it has "
                            f"{', '.join(str(int(s)) for s in scenes[:10])}{', ...' if len(scenes) > 10 else ''})")
        refs = [r for r in refs if r.scene == name]
    if not refs:
        raise ViewError(f"{ds.root}: no frames{f' in split {split}' if split else ''}")
    return refs


def colour(instance: int) -> np.ndarray:
    return PALETTE[(instance - 1) % len(PALETTE)]


def to_world(frame: Frame, points: np.ndarray) -> np.ndarray:
    T = frame.world_from_camera
    return points @ T[:3, :3].T + T[:3, 3]


def log_boxes(rec, path: str, boxes: list, colours: list, labels: list[str], world: np.ndarray) -> None:
    """Oriented boxes (``datagen.io.Box``, camera frame) in the world frame."""
    rr = rerun_sdk()
    from scipy.spatial.transform import Rotation

    R = world[:3, :3]
    rec.log(path, rr.Boxes3D(centers=[R @ b.center + world[:3, 3] for b in boxes],
                             half_sizes=[b.size / 2 for b in boxes],
                             quaternions=[Rotation.from_matrix(R @ b.rotation).as_quat() for b in boxes],
                             colors=colours, labels=labels))


def log_axes(rec, path: str, joints: list, colours: list, world: np.ndarray) -> None:
    """Joint axes (``datagen.io.FrameJoint``, camera frame) as arrows from their origins."""
    rr = rerun_sdk()
    R = world[:3, :3]
    moving = [(j, c) for j, c in zip(joints, colours) if j.type != "fixed"]
    rec.log(path, rr.Arrows3D(origins=[R @ j.origin + world[:3, 3] for j, _ in moving],
                              vectors=[R @ j.axis * AXIS_LENGTH for j, _ in moving],
                              colors=[c for _, c in moving]))


def log_mesh(rec, path: str, mesh_file: Path, box, colour_: np.ndarray, world: np.ndarray) -> None:
    """A mesh in normalized part space, placed by its box (camera frame) into the world."""
    import trimesh

    rr = rerun_sdk()
    m = trimesh.load(mesh_file, force="mesh", process=False)
    v = (m.vertices * box.size) @ box.rotation.T + box.center
    v = v @ world[:3, :3].T + world[:3, 3]
    rec.log(path, rr.Mesh3D(vertex_positions=v, triangle_indices=m.faces, albedo_factor=colour_))


def log_frame(rec, ds: Dataset, frame: Frame) -> None:
    rr = rerun_sdk()
    T, K = frame.world_from_camera, frame.K
    H, W = frame.depth.shape
    rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    rec.log("world/camera", rr.Pinhole(image_from_camera=K, width=W, height=H, camera_xyz=rr.ViewCoordinates.RDF))
    insts = {i.id: i for i in frame.instances}
    rec.log("world/camera/instance", rr.AnnotationContext([(i.id, f"{i.id} {i.category}", colour(i.id))
                                                           for i in frame.instances]))
    rec.log("world/camera/part", rr.AnnotationContext([(p.id, f"{p.id} {insts[p.instance].category} {p.name}",
                                                        colour(p.instance)) for p in frame.parts]))
    rec.log("world/camera/rgb", rr.Image(frame.rgb))
    rec.log("world/camera/depth", rr.DepthImage(frame.depth, meter=1.0))
    rec.log("world/camera/instance", rr.SegmentationImage(frame.instance))
    rec.log("world/camera/part", rr.SegmentationImage(frame.part))
    pts, pix = frame.lift()
    rec.log("world/points", rr.Points3D(to_world(frame, pts), colors=frame.rgb[pix[:, 0], pix[:, 1]], radii=0.004))
    cols = [colour(p.instance) for p in frame.parts]
    log_boxes(rec, "world/boxes", [p.box for p in frame.parts], cols,
              [f"{insts[p.instance].category} {p.name}" for p in frame.parts], T)
    log_axes(rec, "world/joints", [p.joint for p in frame.parts], cols, T)
    rec.log("world/meshes", rr.Clear(recursive=True))
    for p in frame.parts:
        mesh = ds.part_shape_path(p, "watertight.ply")
        if mesh.is_file():
            log_mesh(rec, f"world/meshes/{p.id}", mesh, p.box, colour(p.instance), T)


def write_recording(root: str | Path, out: str | Path, split: str | None = None, scene: int | None = None,
                    frames: int | None = None, progress: bool = False) -> int:
    """The recording of the chosen frames (the first ``frames``); how many it holds."""
    from ..io import FrameError

    rr = rerun_sdk()
    root = Path(root)
    if not is_dataset(root):
        raise ViewError(f"{root}: not a dataset (no dataset.json)")
    ds = Dataset(root)
    refs = select_frames(ds, split, scene)[:frames]
    out = Path(out)
    if out.is_dir():  # the finished recording could not replace it, and its temporary file was left behind
        raise ViewError(f"--out {out}: a folder; give the recording's file name (scene.rrd)")
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("datagen", recording_id=f"datagen-view-{root.name}")
    tmp = out.with_name(f".{out.name}.tmp")
    rec.save(tmp)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    it = refs
    if progress:
        from tqdm import tqdm

        it = tqdm(refs, desc="view", unit="frame")
    for k, ref in enumerate(it):
        rec.set_time("frame", sequence=k)
        rec.log("frame_name", rr.TextLog(f"{ref.split}/{ref.scene}/{ref.frame}"))
        try:
            log_frame(rec, ds, ds.load(ref))
        except FrameError as e:
            rec.flush()
            tmp.unlink(missing_ok=True)
            raise ViewError(str(e)) from None
    rec.flush()
    rec.disconnect()
    tmp.replace(out)
    return len(refs)
