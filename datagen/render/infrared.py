"""The sensor's infrared views (config ``sensor``): the scene under the dot projector and dimmed
ambient light, rendered from each imager with the sensor's own Cycles settings.

``InfraredViews`` adds the projector to a built scene (hidden from the colour renders) and,
around each pass of infrared renders, swaps the scene's lighting and sampling for the sensor's
and puts them back exactly, so the colour frames do not depend on whether a sensor is on. An
infrared view is two passes added: the projector alone, then the dimmed ambient light alone (at
a fraction of the resolution: it is smooth). In one render, Cycles picks one light a sample, and
a sample that picks the room's lamp leaves its pixel without its dot.
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from . import blender_matrix, blender_tmp

with blender_tmp():
    import bpy

from ..geometry import BLENDER_FROM_WORLD, CV_FROM_GL
from ..sensor.views import InfraredSettings

PATTERN_IMAGE = "sensor-dot-pattern"


class InfraredViews:
    """The projector of one built scene and the swap of settings around infrared renders."""

    def __init__(self, settings: InfraredSettings):
        self.settings = settings
        pattern, tan_half, spot_size, power = settings.pattern, settings.tan_half, settings.spot_size, settings.power
        img = bpy.data.images.new(PATTERN_IMAGE, pattern.shape[1], pattern.shape[0], alpha=False, float_buffer=True)
        rgba = np.repeat(np.flipud(pattern)[..., None], 4, axis=2).astype(np.float32)
        rgba[..., 3] = 1.0
        img.pixels.foreach_set(rgba.ravel())
        img.pack()
        light = bpy.data.lights.new("sensor-projector", "SPOT")
        light.energy = float(power)
        light.spot_size = float(spot_size)
        light.spot_blend = 0.0
        light.shadow_soft_size = 0.0  # a point source: sharp projector shadows, as a laser's
        light.use_nodes = True
        _project(light.node_tree, img, tan_half)
        self.projector = bpy.data.objects.new("sensor-projector", light)
        self.projector.hide_render = True
        bpy.context.scene.collection.objects.link(self.projector)

    @contextmanager
    def projected(self, world_from_projector: np.ndarray):
        """The projector's light alone, at ``world_from_projector`` (OpenCV axes), for the renders
        inside the block: the scene's own lights off, so that every sample sees the dots."""
        with self._lighting(self.settings.samples, 0.0, world_from_projector):
            yield

    @contextmanager
    def ambient(self):
        """The scene's own lights dimmed by ``settings.ambient``, the projector off."""
        with self._lighting(self.settings.ambient_samples, self.settings.ambient, None):
            yield

    @contextmanager
    def _lighting(self, samples: int, ambient: float, world_from_projector: np.ndarray | None):
        st = self.settings
        scene = bpy.context.scene
        c = scene.cycles
        saved = {k: getattr(c, k) for k in ("samples", "use_adaptive_sampling", "use_denoising", "max_bounces")}
        bg = scene.world.node_tree.nodes.get("Background") if scene.world is not None else None
        strength = bg.inputs["Strength"].default_value if bg is not None else None
        lamps = [(ob, ob.data.energy) for ob in scene.objects if ob.type == "LIGHT" and ob is not self.projector]
        try:
            c.samples, c.use_adaptive_sampling, c.use_denoising, c.max_bounces = samples, False, st.denoise, st.bounces
            if bg is not None:
                bg.inputs["Strength"].default_value = strength * ambient
            for ob, energy in lamps:
                ob.data.energy = energy * ambient
            if world_from_projector is not None:
                self.projector.matrix_world = blender_matrix(BLENDER_FROM_WORLD @ world_from_projector @ CV_FROM_GL)
                self.projector.hide_render = False
            yield
        finally:
            self.projector.hide_render = True
            for ob, energy in lamps:
                ob.data.energy = energy
            if bg is not None:
                bg.inputs["Strength"].default_value = strength
            for k, v in saved.items():
                setattr(c, k, v)


def _project(nt, img, tan_half: tuple[float, float]) -> None:
    """The lamp's colour from ``img`` along each ray: a spot lamp's Normal coordinate is the ray's
    direction in the lamp's frame (-z forward, as a Blender camera looks), so the image point is
    (x / -z, y / -z) scaled from [-tan, tan] to [0, 1]."""
    nodes, links = nt.nodes, nt.links
    emission = next(n for n in nodes if n.bl_idname == "ShaderNodeEmission")
    coord = nodes.new("ShaderNodeTexCoord")
    sep = nodes.new("ShaderNodeSeparateXYZ")
    links.new(coord.outputs["Normal"], sep.inputs["Vector"])
    neg_z = nodes.new("ShaderNodeMath")
    neg_z.operation = "MULTIPLY"
    neg_z.inputs[1].default_value = -1.0
    links.new(sep.outputs["Z"], neg_z.inputs[0])
    comb = nodes.new("ShaderNodeCombineXYZ")
    for axis, t in zip("XY", tan_half):
        div = nodes.new("ShaderNodeMath")
        div.operation = "DIVIDE"
        links.new(sep.outputs[axis], div.inputs[0])
        links.new(neg_z.outputs[0], div.inputs[1])
        to_unit = nodes.new("ShaderNodeMath")
        to_unit.operation = "MULTIPLY_ADD"  # x / (2 tan) + 0.5
        to_unit.inputs[1].default_value = 0.5 / t
        to_unit.inputs[2].default_value = 0.5
        links.new(div.outputs[0], to_unit.inputs[0])
        links.new(to_unit.outputs[0], comb.inputs[axis])
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Closest"
    tex.extension = "CLIP"
    links.new(comb.outputs["Vector"], tex.inputs["Vector"])
    links.new(tex.outputs["Color"], emission.inputs["Color"])
