"""Build one Blender scene from ``scene.json`` and render its cameras with Cycles.

One render per camera gives every pass: Combined (linear RGB), Z (planar z-depth) and
Object Index (= scene-wide part id) in one multilayer EXR. Data passes are written by
the first surface hit at the pixel centre, never anti-aliased, and the alpha threshold
is 0 so a glass pane labels its pixels like the ray caster does.

World frame: y up. Blender is z up, so every matrix is premultiplied by BLENDER_FROM_WORLD;
OpenCV cameras become Blender cameras through CV_FROM_GL.
"""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..stopping import deferred
from . import blender_matrix as _mat
from . import blender_tmp

with blender_tmp(), deferred():  # a stop signal inside bpy's native start-up ended the process unwound
    import bpy

from ..fileio import private_tmpdir, read_exr
from ..geometry import BLENDER_FROM_WORLD, CV_FROM_GL
from ..mesh import uv_mapped
from ..scene.posed import placed_meshes, room_mesh
from ..scene.spec import CameraSpec, SceneSpec
from .denoise import denoise
from ..sensor.views import InfraredSettings, ambient_camera, upsampled
from .infrared import InfraredViews
from .materials import build_material, is_glass
from ..assets.textures import MaterialSpec

log = logging.getLogger("datagen.render")

# Blender keeps object matrices in float32 and rebuilds matrix_world from location, rotation and
# scale: a stretched, turned object comes back off by up to ~20 float32 steps of its largest
# entry (1.8e-6 seen on a procedural box, configs/fitness.yaml). 1e-5 of that entry still
# catches any real misplacement (50 um on a 5 m scene, far below the 1 mm depth check).
PLACEMENT_TOLERANCE = 1e-5
COMBINED, DEPTH, INDEX = "ViewLayer.Combined", "ViewLayer.Depth.Z", "ViewLayer.Object Index.X"
ALBEDO, NORMAL = "ViewLayer.Denoising Albedo", "ViewLayer.Denoising Normal."  # Cycles' guide passes
SURFACE_NORMAL = "ViewLayer.Normal."  # Cycles' normal pass (world space, Blender's axes), for maps: [normal]


@dataclass
class RenderedFrame:
    camera_id: str
    rgb: np.ndarray  # HxWx3 float32, linear scene-referred
    depth: np.ndarray  # HxW float32 z-depth in metres, 0 where nothing was hit
    part: np.ndarray  # HxW int32 part id, 0 = background / room
    render_seconds: float
    normal: np.ndarray | None = None  # HxWx3 float32 unit normals, OpenCV camera frame, facing the camera; 0 off-hit


def select_device(preference: str = "auto") -> str:
    """Use a GPU (OptiX, CUDA, HIP, oneAPI, Metal) when present and wanted; else the CPU."""
    scene = bpy.context.scene
    if preference != "cpu":
        prefs = bpy.context.preferences.addons["cycles"].preferences
        for kind in ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL"):
            try:
                prefs.compute_device_type = kind
            except TypeError:
                continue
            prefs.refresh_devices()
            devs = [d for d in prefs.devices if d.type == kind]
            if devs:
                for d in prefs.devices:
                    d.use = d.type == kind
                scene.cycles.device = "GPU"
                return f"{kind}: " + ", ".join(d.name for d in devs)
        if preference == "gpu":
            raise RuntimeError("render.device is 'gpu' but Cycles finds no GPU")
    scene.cycles.device = "CPU"
    return "CPU"


class BlenderSession:
    """One worker's Blender: reset per scene so memory stays flat over many scenes."""

    def __init__(self, device: str = "auto", threads: int = 0, tmp_root: Path | None = None, normals: bool = False,
                 infrared: InfraredSettings | None = None):
        """``tmp_root``: where the render's scratch folder goes (the output folder, so a killed
        worker's files are cleaned with the rest of its leftovers); else the system temp.
        ``normals``: also render Cycles' normal pass (``RenderedFrame.normal``); ``infrared``:
        every scene gets the sensor's projector (``render_infrared``)."""
        self.normals = normals
        self.infrared = infrared
        self.views: InfraredViews | None = None
        self.device_pref = device
        self.threads = threads
        self.device = None
        if tmp_root is not None:
            self.tmp = Path(tmp_root) / f".tmp-render-{os.getpid()}"
            self.tmp.mkdir(parents=True, exist_ok=True)
        else:
            self.tmp = private_tmpdir("render")
        self.build_seconds = 0.0
        self.placed: list = []  # (Blender object, PlacedMesh) of the scene built last

    def _reset(self, spec: SceneSpec) -> None:
        with blender_tmp():
            bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.data.orphans_purge(do_recursive=True)
        scene = bpy.context.scene
        scene.render.engine = "CYCLES"
        first = self.device is None
        self.device = select_device(self.device_pref)
        if first:
            log.info("Cycles renders on %s", self.device)
        r = spec.render
        c = scene.cycles
        c.samples = int(r.samples)
        c.use_adaptive_sampling = r.adaptive_threshold > 0
        c.adaptive_threshold = float(r.adaptive_threshold)
        # Cycles cleans the guides with the colour's network; another one means denoising here
        self.guide_quality = (r.denoise_prefilter_quality if r.denoise and r.denoise_guides
                              and r.denoise_prefilter == "accurate" else None)
        self.denoise_quality = r.denoise_quality
        c.use_denoising = bool(r.denoise) and self.guide_quality is None
        if first and self.guide_quality and self.device != "CPU":
            log.warning("render.denoise_prefilter_quality denoises on the CPU while Cycles renders on %s; "
                        "unset, Cycles would denoise on the card", self.device)
        c.max_bounces = int(r.max_bounces)
        c.use_animated_seed = False
        c.denoising_input_passes = "RGB_ALBEDO_NORMAL" if r.denoise_guides else "RGB"
        c.denoising_prefilter = r.denoise_prefilter.upper()
        c.use_light_tree = bool(r.light_tree)
        c.caustics_reflective = c.caustics_refractive = bool(r.caustics)
        c.sample_clamp_indirect = float(r.clamp_indirect)
        c.denoising_quality = r.denoise_quality.upper()
        c.denoising_use_gpu = c.device == "GPU"  # OpenImageDenoise on the card that rendered
        c.diffuse_bounces, c.glossy_bounces = int(r.diffuse_bounces), int(r.glossy_bounces)
        c.transmission_bounces, c.transparent_max_bounces = int(r.transmission_bounces), int(r.transparent_bounces)
        c.use_guiding = bool(r.path_guiding)
        c.use_auto_tile = True
        c.tile_size = int(r.tile_size)
        c.debug_use_spatial_splits = bool(r.bvh_spatial_splits)
        c.texture_limit_render = str(r.texture_limit) if r.texture_limit else "OFF"
        c.sampling_pattern = r.sampling_pattern.upper()
        scene.render.threads_mode = "FIXED" if self.threads else "AUTO"
        if self.threads:
            scene.render.threads = self.threads
        scene.render.use_persistent_data = bool(r.persistent_data)
        scene.view_settings.view_transform = "Standard"
        scene.view_settings.look = "None"
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0
        vl = scene.view_layers[0]
        vl.use_pass_z = True
        vl.use_pass_object_index = True
        vl.use_pass_normal = self.normals
        vl.pass_alpha_threshold = 0.0
        vl.cycles.denoising_store_passes = self.guide_quality is not None
        s = scene.render.image_settings
        s.media_type = "MULTI_LAYER_IMAGE"
        s.file_format = "OPEN_EXR_MULTILAYER"
        s.color_depth = "32"
        s.exr_codec = "NONE"  # a scratch file read back at once: ZIP cost 0.07 s a frame to write and read

    def _world(self, spec: SceneSpec) -> None:
        L = spec.lighting
        world = bpy.data.worlds.new("world")
        bpy.context.scene.world = world
        world.use_nodes = True
        nt = world.node_tree
        bg = nt.nodes.get("Background")
        hdr_scale = L.hdr.scale if L.hdr is not None and L.hdr.scale is not None else 1.0
        bg.inputs["Strength"].default_value = float(L.strength) * float(hdr_scale)
        if L.hdr is not None:
            env = nt.nodes.new("ShaderNodeTexEnvironment")
            env.image = bpy.data.images.load(L.hdr.path, check_existing=True)
            if spec.render.world_map_resolution:
                world.cycles.sampling_method = "MANUAL"
                world.cycles.sample_map_resolution = spec.render.world_map_resolution
            tc = nt.nodes.new("ShaderNodeTexCoord")
            mp = nt.nodes.new("ShaderNodeMapping")
            mp.inputs["Rotation"].default_value = (0.0, 0.0, float(L.rotation))
            nt.links.new(tc.outputs["Generated"], mp.inputs["Vector"])
            nt.links.new(mp.outputs["Vector"], env.inputs["Vector"])
            nt.links.new(env.outputs["Color"], bg.inputs["Color"])
        a = L.area_light
        if a is not None:
            light = bpy.data.lights.new("area", "AREA")
            light.size = a.size
            light.energy = a.power
            light.color = a.color
            ob = bpy.data.objects.new("area", light)
            ob.matrix_world = _mat(BLENDER_FROM_WORLD @ _translation(a.position) @ _facing_down())
            bpy.context.scene.collection.objects.link(ob)

    def _room(self, spec: SceneSpec) -> None:
        m = room_mesh(spec.room)
        v, uv, f = uv_mapped(m, scale=1.0)
        mesh = bpy.data.meshes.new("room")
        mesh.from_pydata((v @ BLENDER_FROM_WORLD[:3, :3].T).tolist(), [], f.tolist())
        layer = mesh.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", uv.astype(np.float32).ravel())
        detail = spec.render.indirect_detail
        floor_mat = build_material(spec.room.floor_material or MaterialSpec(family="concrete"), "floor", detail)
        wall_mat = build_material(spec.room.wall_material or MaterialSpec(family="paint"), "wall", detail)
        mesh.materials.append(floor_mat)
        mesh.materials.append(wall_mat)
        n_floor = 12  # the first box of room_mesh is the floor slab
        idx = np.ones(len(f), dtype=np.int32)
        idx[:n_floor] = 0
        mesh.polygons.foreach_set("material_index", idx)
        ob = bpy.data.objects.new("room", mesh)
        ob.pass_index = 0
        bpy.context.scene.collection.objects.link(ob)

    def _instances(self, spec: SceneSpec) -> None:
        """Import each mesh file once per placement in the model frame, then place it.

        The mesh-to-model matrix is baked into the mesh data and the object gets the
        rest (a rigid motion times a diagonal scale), so the product is exact even when
        it has shear (posed.py); ``_check_placement`` proves it for every object. All
        meshes are imported before any object is linked: every operator call updates the
        view layer, so imports into a growing scene cost quadratic time (9 s of a 269-object
        scene's build).
        """
        ids = spec.part_ids()
        built: dict[str, bpy.types.Material] = {}

        def mat_for(mspec: MaterialSpec):
            if mspec.id not in built:
                built[mspec.id] = build_material(mspec, None, spec.render.indirect_detail)
            return built[mspec.id]

        placed = [(inst, pm, (pm.mesh, np.round(pm.mesh_matrix, 12).tobytes()))
                  for inst in spec.instances for pm in placed_meshes(inst)]
        meshes: dict[tuple, bpy.types.Mesh] = {}
        for _, pm, key in placed:
            if key not in meshes:
                meshes[key] = _import_mesh(pm.mesh, pm.mesh_matrix)
        for inst, pm, key in placed:
            ob = bpy.data.objects.new(Path(pm.mesh).stem, meshes[key])
            bpy.context.scene.collection.objects.link(ob)
            ob.matrix_world = _mat(BLENDER_FROM_WORLD @ pm.object_matrix)
            ob.pass_index = ids[(inst.id, pm.part)]
            choice = spec.part_materials.get(f"{inst.id}/{pm.part}")
            if choice:
                for slot in ob.material_slots:
                    original = slot.material
                    slot.link = "OBJECT"
                    slot.material = mat_for(choice.glass if original is not None and is_glass(original)
                                            else choice.surface)
                if not ob.material_slots:
                    ob.data.materials.append(mat_for(choice.surface))
            self.placed.append((ob, pm))

    def _check_placement(self) -> None:
        """Fail loudly when Blender places any mesh other than where the spec puts it."""
        bpy.context.view_layer.update()
        for ob, pm in self.placed:
            want = BLENDER_FROM_WORLD @ pm.object_matrix
            got = np.array(ob.matrix_world)
            err = np.abs(got - want).max() / max(1.0, np.abs(want).max())
            if err > PLACEMENT_TOLERANCE:
                raise RuntimeError(f"Blender placed {pm.mesh} (part {pm.part}) off its spec by {err:.2e} "
                                   f"(matrix_world {got.tolist()} for {want.tolist()})")

    def build(self, spec: SceneSpec) -> None:
        t = time.perf_counter()
        self._reset(spec)
        self._world(spec)
        self._room(spec)
        self.placed = []
        self._instances(spec)
        self._check_placement()
        cam = bpy.data.cameras.new("camera")
        cam.sensor_fit = "HORIZONTAL"
        cam.sensor_width = 36.0
        cam.clip_start = 0.01
        cam.clip_end = 200.0
        self.camera = bpy.data.objects.new("camera", cam)
        bpy.context.scene.collection.objects.link(self.camera)
        bpy.context.scene.camera = self.camera
        self.views = InfraredViews(self.infrared) if self.infrared is not None else None
        self.build_seconds = time.perf_counter() - t

    def pose(self, spec: SceneSpec) -> None:
        """Move the built scene's parts to ``spec``'s joint states: a later state of the scene
        last built (states.scene_at_state), the same meshes in the same order, nothing built again."""
        t = time.perf_counter()
        placed = [pm for inst in spec.instances for pm in placed_meshes(inst)]
        if [pm.mesh for pm in placed] != [pm.mesh for _, pm in self.placed]:
            raise RuntimeError(f"scene {spec.scene_id}: pose() of another scene than the one built")
        self.placed = [(ob, pm) for (ob, _), pm in zip(self.placed, placed)]
        for ob, pm in self.placed:
            ob.matrix_world = _mat(BLENDER_FROM_WORLD @ pm.object_matrix)
        self._check_placement()
        self.build_seconds = time.perf_counter() - t

    def render(self, cam: CameraSpec) -> RenderedFrame:
        ch, seconds = self._render_channels(cam)
        rgb, depth, index = ch[COMBINED][..., :3].astype(np.float32), ch[DEPTH], ch[INDEX]
        if self.guide_quality is not None:
            t = time.perf_counter()
            rgb = denoise(rgb, ch[ALBEDO], np.stack([ch[NORMAL + a] for a in "XYZ"], -1),
                          self.denoise_quality, self.guide_quality, self.threads)
            seconds += time.perf_counter() - t  # counted as Cycles' own denoiser is
        hit = depth < 1e9
        normal = camera_normals(ch, cam, hit) if self.normals else None
        return RenderedFrame(cam.id, rgb, np.where(hit, depth, 0.0).astype(np.float32),
                             np.rint(index).astype(np.int32), seconds, normal)

    def render_infrared(self, cams: list[CameraSpec], world_from_projector: np.ndarray) -> tuple[list, list]:
        """The linear infrared images (HxW float32) of the imagers ``cams`` under the projector at
        ``world_from_projector`` (OpenCV axes), and where each hit a surface (HxW bool: elsewhere
        nothing returns the projector's light); the caller times the sensor stage as a whole.
        Each image is the projector's pass plus the ambient pass upsampled (``InfraredViews``)."""
        if self.views is None:
            raise RuntimeError("render_infrared: the session was made without infrared settings")
        images, hits = [], []
        with self.views.projected(world_from_projector):
            for cam in cams:
                ch, _ = self._render_channels(cam)
                images.append(_grey(ch))
                hits.append(ch[DEPTH] < 1e9)
        if self.views.settings.ambient > 0:
            with self.views.ambient():
                for k, cam in enumerate(cams):
                    ch, _ = self._render_channels(ambient_camera(cam, self.views.settings.ambient_scale))
                    images[k] = images[k] + upsampled(_grey(ch), images[k].shape)
        return images, hits

    def _render_channels(self, cam: CameraSpec) -> tuple[dict, float]:
        """One Cycles render of ``cam``: its EXR channels and the seconds it took."""
        scene = bpy.context.scene
        K = np.asarray(cam.K)
        W, H = cam.width, cam.height
        scene.render.resolution_x, scene.render.resolution_y = W, H
        scene.render.resolution_percentage = 100
        data = self.camera.data
        data.lens = K[0, 0] * data.sensor_width / W
        data.shift_x = ((W - 1) / 2 - K[0, 2]) / W  # Blender's image centre is OpenCV's ((W-1)/2, (H-1)/2)
        data.shift_y = (K[1, 2] - (H - 1) / 2) / W
        self.camera.matrix_world = _mat(BLENDER_FROM_WORLD @ np.asarray(cam.world_from_camera) @ CV_FROM_GL)
        scene.cycles.seed = int(cam.seed)
        out = self.tmp / f"frame-{os.getpid()}.exr"
        scene.render.filepath = str(out)
        t = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        seconds = time.perf_counter() - t
        ch = read_exr(out)
        out.unlink()
        return ch, seconds

    def close(self) -> None:
        import shutil

        shutil.rmtree(self.tmp, ignore_errors=True)


def _grey(ch: dict) -> np.ndarray:
    """An infrared render's linear intensity (HxW float32): the imagers see no colour."""
    return ch[COMBINED][..., :3].mean(axis=-1).astype(np.float32)


def camera_normals(ch: dict, cam: CameraSpec, hit: np.ndarray) -> np.ndarray:
    """Cycles' normal pass in the OpenCV camera frame, unit length, turned to face the camera
    (a back face seen through an open edge), 0 where nothing was hit."""
    n_blender = np.stack([ch[SURFACE_NORMAL + a] for a in "XYZ"], -1).astype(np.float64)
    camera_from_blender = np.asarray(cam.world_from_camera)[:3, :3].T @ BLENDER_FROM_WORLD[:3, :3].T
    n = n_blender @ camera_from_blender.T
    H, W = hit.shape
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(np.asarray(cam.K)).T
    n = np.where(((n * rays).sum(-1) > 0)[..., None], -n, n)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(length > 1e-9, n / np.maximum(length, 1e-9), 0.0)
    return np.where(hit[..., None], n, 0.0).astype(np.float32)


def _import_mesh(path: str, mesh_matrix: np.ndarray):
    """One OBJ file as mesh data with ``mesh_matrix`` baked in; the importer's object is removed."""
    bpy.ops.wm.obj_import(filepath=path, forward_axis="Y", up_axis="Z", use_split_objects=False,
                          use_split_groups=False, validate_meshes=False)
    ob = bpy.context.selected_objects[0]
    mesh = ob.data
    bpy.data.objects.remove(ob)
    mesh.transform(_mat(mesh_matrix))
    if np.linalg.det(mesh_matrix[:3, :3]) < 0:
        mesh.flip_normals()  # Mesh.transform keeps the winding of a mirrored mesh
    return mesh


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _facing_down() -> np.ndarray:
    """An area light (which shines along its local -z) pointing at the floor in y-up world."""
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    return T
