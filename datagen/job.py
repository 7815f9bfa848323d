"""The scene job: sample -> render -> export -> check -> finish, and what it reports.

A job is (split, scene index); its result depends on nothing else, so where it runs
(executors.py) never changes a dataset. ``SceneWorker`` keeps one worker's state -- the
``WorkerSetup`` (config, manifest, HDR pools, output folder), one Blender session -- for many
jobs. A scene is written into a hidden temp folder and renamed into place when every frame is
written (and, with ``check``, ``validate --deep`` has looked at it: ``check.json``).
"""
from __future__ import annotations

import errno
import json
import os
import time
import traceback
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .assets.library import asset_roots
from .assets.manifest import Manifest
from .assets.model import AssetError
from .config import Config
from .export.flow import frame_flow
from .export.writer import finish_scene, write_flow, write_frame, write_sensor_depth
from .faults import checkpoint
from .fileio import write_json
from .layout import CHECK_FILE, SCENE_FILE, frame_name, scene_tmp_dir
from .native import native_output
from .roots import Roots
from .scene.sample import SamplingSeconds, SceneFailed, sample_scene
from .scene.spec import SceneSpec
from .scene.states import scene_at_state
from .sensor.views import frame_sensor_depth, imager_cameras, infrared_settings
from .stopping import deferred

LOG_DIR = "logs"


@contextmanager
def in_blender(log_file: Path | None):
    """Around a call into Blender: its output to the worker's log, and a stop signal held to the
    call's end. Blender's C code calls our Python back (Cycles' engine, the importers); ``Stopped``
    raised there was printed and swallowed, or crashed the process before it could remove its temp
    folders. A stop waits for the current build or render; a second signal still exits at once."""
    with deferred(), native_output(log_file):
        yield


class DiskFull(OSError):
    """No space left on the device: the run stops (finished scenes are kept)."""

    @classmethod
    def of(cls, e: OSError) -> "DiskFull":
        return cls(errno.ENOSPC, os.strerror(errno.ENOSPC), e.filename)


@dataclass(frozen=True)
class WorkerSetup:
    """What every worker of a run holds: made once by the driver, sent to each worker."""

    cfg: Config
    manifest: Manifest
    pools: dict  # split -> HDR maps
    out: Path
    check: bool = False
    verbose: bool = True

    def payload(self) -> tuple:
        """Plain data for a spawned process or a Ray actor (``from_payload`` undoes it)."""
        return self.cfg.model_dump_json(), json.dumps(self.manifest.to_json()), self.pools, str(self.out), self.check, \
            self.verbose

    @classmethod
    def from_payload(cls, cfg_json, man_json, pools, out, check, verbose) -> "WorkerSetup":
        return cls(Config.model_validate_json(cfg_json), Manifest.from_json(json.loads(man_json)), pools, Path(out),
                   check, verbose)


@dataclass
class StageSeconds:
    """Seconds a scene spent in each stage (summed over a run in RunSummary.seconds)."""

    scene: float = 0.0
    placement: float = 0.0
    cameras: float = 0.0
    build: float = 0.0
    render: float = 0.0
    export: float = 0.0
    check: float = 0.0
    sensor: float = 0.0  # config sensor: the infrared renders and their matching


@dataclass
class SceneCheck:
    """``validate --deep`` of one scene before it was moved into place (check.json)."""

    ok: bool
    errors: list[str]
    frames: dict[str, dict]  # frame id -> depth_median_mm, part_agreement, ok

    @property
    def failed_frames(self) -> int:
        return sum(not f["ok"] for f in self.frames.values())


@dataclass
class SceneResult:
    split: str
    index: int
    frames: int = 0
    error: str = ""
    seconds: StageSeconds = field(default_factory=StageSeconds)
    camera_rejections: dict[str, int] = field(default_factory=dict)
    cameras_sampled: int = 0
    skipped_models: dict[str, str] = field(default_factory=dict)
    check: SceneCheck | None = None
    worker: int = 0  # pid


def check_written_scene(tmp: Path, final: Path, hfov_deg: float, roots: Roots) -> SceneCheck:
    """``validate --deep`` of a scene in its temp folder; the result goes to check.json, with the
    scene named by its final folder."""
    from .validate.checks import Report, check_scene

    rep = Report()
    check_scene(tmp, rep, None, True, hfov_deg, roots)
    failed = {p.frame for p in rep.errors if p.frame}
    frames = {c.frame.rsplit("/", 1)[1]: {"depth_median_mm": c.depth_median_mm, "part_agreement": c.part_agreement}
              for c in rep.deep}
    for fid, f in frames.items():
        f["ok"] = fid not in failed
    result = SceneCheck(rep.ok, [str(p).replace(str(tmp), str(final.name)) for p in rep.errors], frames)
    write_json(tmp / CHECK_FILE, asdict(result))
    return result


class SceneWorker:
    """One worker's state: the setup and one Blender session, for many scenes."""

    def __init__(self, setup: WorkerSetup):
        self.setup, self.cfg = setup, setup.cfg
        self.out = Path(setup.out)
        self.roots = asset_roots(setup.cfg, setup.manifest).with_dataset(self.out)
        self.log_file = None if setup.verbose else self.out / LOG_DIR / f"worker-{os.getpid()}.log"
        self.session = None

    def run(self, split: str, index: int) -> SceneResult:
        res = SceneResult(split, index, worker=os.getpid())
        t0 = time.perf_counter()
        sampling = SamplingSeconds()
        try:
            spec = sample_scene(self.cfg, self.setup.manifest, split, index, self.setup.pools[split], sampling)
        except (SceneFailed, AssetError) as e:
            res.error = str(e)
            return res
        res.seconds.scene = time.perf_counter() - t0
        res.seconds.placement, res.seconds.cameras = sampling.placement, sampling.cameras
        res.cameras_sampled = spec.log.cameras_sampled
        res.skipped_models = spec.log.skipped_models
        res.camera_rejections = spec.log.camera_rejections
        self.render_scene(spec, res)
        return res

    def _session(self):
        from .render.blender import BlenderSession

        if self.session is None:
            infrared = infrared_settings(self.cfg.sensor) if self.cfg.sensor.on else None
            with in_blender(self.log_file):
                self.session = BlenderSession(self.cfg.render.device, self.cfg.render.threads, self.out,
                                              normals="normal" in self.cfg.maps, infrared=infrared)
        return self.session

    def render_scene(self, spec: SceneSpec, res: SceneResult) -> None:
        session = self._session()
        split_dir = self.out / spec.split
        split_dir.mkdir(parents=True, exist_ok=True)
        tmp = scene_tmp_dir(split_dir, spec.scene_id)
        tmp.mkdir(parents=True, exist_ok=True)
        previous, seen = {}, []
        for k in range(1 + len(spec.states)):
            view = scene_at_state(spec, k)
            with in_blender(self.log_file):
                if k == 0:
                    session.build(spec)
                else:
                    session.pose(view)  # a later joint state: the parts move, nothing is built again
            spec.log.device = session.device
            res.seconds.build += session.build_seconds
            current = {}
            for cam, base in zip(view.cameras, spec.cameras):
                with in_blender(self.log_file):
                    fr = session.render(cam)
                res.seconds.render += fr.render_seconds
                t = time.perf_counter()
                state = {"index": k, "count": 1 + len(spec.states), "camera": base.id} if spec.states else None
                write_frame(tmp / cam.id, view, cam, fr.rgb, fr.depth, fr.part,
                            depth_mm_png=self.cfg.render.depth_mm_png, maps=tuple(self.cfg.maps), normal=fr.normal,
                            state=state)
                current[base.id] = (fr.depth, fr.part)
                seen.append((k, cam, fr.depth > 0))
                res.seconds.export += time.perf_counter() - t
                res.frames += 1
            if previous:
                t = time.perf_counter()
                self._write_flows(tmp, spec, k - 1, previous, current)
                res.seconds.export += time.perf_counter() - t
            previous = current
        if spec.sensor is not None:
            self._write_sensor_depths(session, spec, tmp, seen, res)
        spec.write(tmp / SCENE_FILE, self.roots)
        if self.setup.check:
            t = time.perf_counter()
            res.check = check_written_scene(tmp, split_dir / spec.scene_id, self.cfg.camera.hfov_deg, self.roots)
            res.seconds.check = time.perf_counter() - t
        finish_scene(tmp, split_dir / spec.scene_id)
        checkpoint("scene_done")

    def _write_sensor_depths(self, session, spec: SceneSpec, tmp: Path, seen: list, res: SceneResult) -> None:
        """Every frame's depth_sensor.exr, after all colour renders: a render at the imagers' size
        changes Cycles' next render at the colour size in its last bits, so the colour frames are
        byte for byte those of a dataset without the sensor only if none follows one. ``seen``:
        (state, camera, where the colour camera's ray met a surface) of each frame."""
        t = time.perf_counter()
        posed = None
        for k, cam, hit in seen:
            if spec.states and posed != k:
                with in_blender(self.log_file):
                    session.pose(scene_at_state(spec, k))
                posed = k
            imagers, world_from_projector = imager_cameras(spec.sensor, cam)
            with in_blender(self.log_file):
                (left, right), (left_hit, _) = session.render_infrared(imagers, world_from_projector)
            write_sensor_depth(tmp / cam.id, frame_sensor_depth(spec.sensor, cam, left, right, left_hit, hit))
        res.seconds.sensor += time.perf_counter() - t

    @staticmethod
    def _write_flows(tmp: Path, spec: SceneSpec, k: int, frames: dict, following: dict) -> None:
        """Flow of each camera's frame at state ``k`` into its frame at k + 1 (by camera id:
        depth and part mask of each), by the part motions scene.json records for state k + 1."""
        motions = {pid: np.asarray(T) for pid, T in spec.states[k].from_previous.items()}
        for cam in spec.cameras:
            (depth, part), (depth_next, part_next) = frames[cam.id], following[cam.id]
            flow = frame_flow(depth, part, cam.K, cam.world_from_camera, motions, depth_next, part_next)
            write_flow(tmp / frame_name(cam.id, k), flow)

    def safe_run(self, split: str, index: int) -> SceneResult:
        """``run``, with a crash in one scene turned into its error (a full disk stops all)."""
        try:
            return self.run(split, index)
        except Exception as e:  # a crash in one scene must not take the run down
            if isinstance(e, OSError) and e.errno == errno.ENOSPC:
                raise DiskFull.of(e) from None
            return SceneResult(split, index, error=f"{e.__class__.__name__}: {e}\n{traceback.format_exc(limit=4)}")

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None
