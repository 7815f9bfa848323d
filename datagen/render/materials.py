"""Blender node trees for the material specs chosen by the scene stage."""
from __future__ import annotations

import bpy

from ..assets.textures import MaterialSpec


def _coords(nt, scale: float, rotation: float = 0.0):
    tc = nt.nodes.new("ShaderNodeTexCoord")
    mp = nt.nodes.new("ShaderNodeMapping")
    mp.inputs["Scale"].default_value = (scale, scale, scale)
    mp.inputs["Rotation"].default_value = (0.0, 0.0, rotation)
    nt.links.new(tc.outputs["Object"], mp.inputs["Vector"])
    return mp.outputs["Vector"]


def _ramp(nt, fac, c1, c2):
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.inputs["A"].default_value = (*c1, 1.0)
    mix.inputs["B"].default_value = (*c2, 1.0)
    nt.links.new(fac, mix.inputs["Factor"])
    return mix.outputs["Result"]


def _bump(nt, height, strength: float, bsdf):
    if strength <= 0:
        return
    b = nt.nodes.new("ShaderNodeBump")
    b.inputs["Strength"].default_value = strength
    nt.links.new(height, b.inputs["Height"])
    nt.links.new(b.outputs["Normal"], bsdf.inputs["Normal"])


def build_material(spec: MaterialSpec, name: str | None = None, indirect_detail: bool = True) -> bpy.types.Material:
    """A Principled-BSDF node tree for a material spec (family and parameters).

    ``indirect_detail=False``: only camera rays (and those through glass) see the bump and the
    fine octaves of procedural textures (``_detail_for_camera``).
    """
    mat = _build(spec, name)
    if not indirect_detail:
        _detail_for_camera(mat.node_tree)
    return mat


def _detail_for_camera(nt) -> None:
    """Leave the bump (or normal map) and all but one octave of noise out where a bounce ray lands.

    A bump evaluates its height texture twice more (at offsets) and each octave of noise is
    another evaluation; on the procedural frames they are a fifth of the sampling time, and
    where a bounce lands their detail averages out of the light it carries. Camera rays and
    transmission rays (what glass shows) keep both. Cycles skips the branch of a Mix Shader
    whose weight is 0, so the other rays never evaluate the bump.
    """
    textures = [n for n in nt.nodes if n.bl_idname in ("ShaderNodeTexNoise", "ShaderNodeTexWave")]
    bsdf = nt.nodes.get("Principled BSDF")
    bumped = bsdf is not None and bsdf.inputs["Normal"].is_linked
    if not (textures or bumped):
        return
    path = nt.nodes.new("ShaderNodeLightPath")
    seen = nt.nodes.new("ShaderNodeMath")
    seen.operation = "MAXIMUM"
    nt.links.new(path.outputs["Is Camera Ray"], seen.inputs[0])
    nt.links.new(path.outputs["Is Transmission Ray"], seen.inputs[1])
    for tex in textures:
        detail = nt.nodes.new("ShaderNodeMath")
        detail.operation = "MULTIPLY_ADD"  # 1 octave, or all of them where seen
        nt.links.new(seen.outputs["Value"], detail.inputs[0])
        detail.inputs[1].default_value = tex.inputs["Detail"].default_value - 1.0
        detail.inputs[2].default_value = 1.0
        nt.links.new(detail.outputs["Value"], tex.inputs["Detail"])
    if not bumped:
        return
    plain = nt.nodes.new("ShaderNodeBsdfPrincipled")
    for prop in ("distribution", "subsurface_method"):
        setattr(plain, prop, getattr(bsdf, prop))
    for src, dst in zip(bsdf.inputs, plain.inputs):
        if src.name == "Normal":
            continue
        if src.is_linked:
            nt.links.new(src.links[0].from_socket, dst)
        elif hasattr(src, "default_value"):
            dst.default_value = src.default_value
    mix = nt.nodes.new("ShaderNodeMixShader")
    nt.links.new(seen.outputs["Value"], mix.inputs["Fac"])
    nt.links.new(plain.outputs["BSDF"], mix.inputs[1])
    nt.links.new(bsdf.outputs["BSDF"], mix.inputs[2])
    nt.links.new(mix.outputs["Shader"], nt.nodes.get("Material Output").inputs["Surface"])


# Procedural families: wave grain (scale, distortion) of the wood families; planks of the floor
WOOD_GRAIN = {"wood": (1.5, 6.0), "wood_floor": (1.5, 6.0), "laminate": (3.0, 2.0)}
GRAIN_DETAIL = 3.0
PLANK = {"Scale": 1.0, "Brick Width": 2.5, "Row Height": 0.25, "Mortar Size": 0.005}
WOOD_BUMP = 0.5  # of the spec's bump
TILE_SHADE, MORTAR_SHADE, TILE_BUMP = 0.9, 0.6, 0.3
# noise families: noise scale, colour spread around the ramp's middle, share of the spec's bump
NOISE_SCALE = {"carpet": 200.0, "concrete": 8.0, "plaster": 30.0, "brushed_steel": 60.0}
NOISE_SPREAD = {"concrete": 0.6, "carpet": 0.4, "plaster": 0.2, "paint": 0.05}
NOISE_BUMP = {"concrete": 1.0, "plaster": 1.0, "carpet": 1.0}
NOISE_DEFAULTS = {"scale": 10.0, "spread": 0.1, "bump": 0.2, "detail": 6.0}
TWO_TONE = ("concrete", "carpet")  # noise families ramping between both colours
BRUSH_STRETCH, BRUSH_ANISOTROPY = 0.05, 0.6


def _build(spec: MaterialSpec, name: str | None) -> bpy.types.Material:
    mat = bpy.data.materials.new(name or spec.id or "material")
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = nt.nodes.get("Principled BSDF")
    bsdf.inputs["Roughness"].default_value = spec.get("roughness")
    bsdf.inputs["Metallic"].default_value = spec.get("metallic")
    build = FAMILIES.get(spec.family, _noise_family)
    build(nt, bsdf, spec, tuple(spec.get("color"))[:3], tuple(spec.get("color2"))[:3])
    return mat


def _glass(nt, bsdf, spec: MaterialSpec, c1, c2) -> None:
    bsdf.inputs["Base Color"].default_value = (*c1, 1.0)
    bsdf.inputs["Transmission Weight"].default_value = 1.0
    bsdf.inputs["IOR"].default_value = spec.get("ior")


def _texture(nt, bsdf, spec: MaterialSpec, c1, c2) -> None:
    """Image maps (colour, roughness, normal) box-projected."""
    maps = spec.maps
    vec = _coords(nt, spec.get("scale"), spec.get("rotation"))
    for key, socket, colorspace in (("color", "Base Color", "sRGB"), ("roughness", "Roughness", "Non-Color"),
                                    ("normal", None, "Non-Color")):
        if key not in maps:
            continue
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.load(maps[key], check_existing=True)
        tex.image.colorspace_settings.name = colorspace
        tex.projection = "BOX"
        tex.projection_blend = 0.2
        nt.links.new(vec, tex.inputs["Vector"])
        if socket:
            nt.links.new(tex.outputs["Color"], bsdf.inputs[socket])
        else:
            nm = nt.nodes.new("ShaderNodeNormalMap")
            nt.links.new(tex.outputs["Color"], nm.inputs["Color"])
            nt.links.new(nm.outputs["Normal"], bsdf.inputs["Normal"])


def _wood(nt, bsdf, spec: MaterialSpec, c1, c2) -> None:
    """Wave grain; the floor's is cut into planks."""
    fam = spec.family
    vec = _coords(nt, spec.get("scale"), spec.get("rotation"))
    wave = nt.nodes.new("ShaderNodeTexWave")
    wave.inputs["Scale"].default_value, wave.inputs["Distortion"].default_value = WOOD_GRAIN[fam]
    wave.inputs["Detail"].default_value = GRAIN_DETAIL
    nt.links.new(vec, wave.inputs["Vector"])
    fac = wave.outputs["Fac"]
    if fam == "wood_floor":
        brick = nt.nodes.new("ShaderNodeTexBrick")
        for key, v in PLANK.items():
            brick.inputs[key].default_value = v
        nt.links.new(vec, brick.inputs["Vector"])
        mul = nt.nodes.new("ShaderNodeMath")
        mul.operation = "MULTIPLY"
        nt.links.new(fac, mul.inputs[0])
        nt.links.new(brick.outputs["Fac"], mul.inputs[1])
        fac = mul.outputs["Value"]
    nt.links.new(_ramp(nt, fac, c1, c2), bsdf.inputs["Base Color"])
    _bump(nt, fac, spec.get("bump") * WOOD_BUMP, bsdf)


def _tiles(nt, bsdf, spec: MaterialSpec, c1, c2) -> None:
    vec = _coords(nt, spec.get("scale"), spec.get("rotation"))
    brick = nt.nodes.new("ShaderNodeTexBrick")
    brick.offset = 0.0
    brick.inputs["Color1"].default_value = (*c1, 1.0)
    brick.inputs["Color2"].default_value = (*[TILE_SHADE * c for c in c1], 1.0)
    brick.inputs["Mortar"].default_value = (*[MORTAR_SHADE * c for c in c2], 1.0)
    brick.inputs["Brick Width"].default_value = 1.0
    brick.inputs["Row Height"].default_value = 1.0
    nt.links.new(vec, brick.inputs["Vector"])
    nt.links.new(brick.outputs["Color"], bsdf.inputs["Base Color"])
    _bump(nt, brick.outputs["Fac"], TILE_BUMP, bsdf)


def _noise_family(nt, bsdf, spec: MaterialSpec, c1, c2) -> None:
    """Noise-based families: painted metal, brushed steel, plastic, concrete, carpet, paint, plaster."""
    fam, scale = spec.family, spec.get("scale")
    vec = _coords(nt, scale, spec.get("rotation"))
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = NOISE_SCALE.get(fam, NOISE_DEFAULTS["scale"])
    noise.inputs["Detail"].default_value = NOISE_DEFAULTS["detail"]
    if fam == "brushed_steel":
        vec.node.inputs["Scale"].default_value = (scale * BRUSH_STRETCH, scale, scale)
        bsdf.inputs["Anisotropic"].default_value = BRUSH_ANISOTROPY
    nt.links.new(vec, noise.inputs["Vector"])
    spread = NOISE_SPREAD.get(fam, NOISE_DEFAULTS["spread"])
    fac = nt.nodes.new("ShaderNodeMapRange")
    fac.inputs["To Min"].default_value = 0.5 - spread / 2
    fac.inputs["To Max"].default_value = 0.5 + spread / 2
    nt.links.new(noise.outputs["Factor"], fac.inputs["Value"])
    nt.links.new(_ramp(nt, fac.outputs["Result"], c1, c2 if fam in TWO_TONE else c1), bsdf.inputs["Base Color"])
    if fam == "carpet":
        bsdf.inputs["Roughness"].default_value = 1.0
    _bump(nt, noise.outputs["Factor"], spec.get("bump") * NOISE_BUMP.get(fam, NOISE_DEFAULTS["bump"]), bsdf)


FAMILIES = {"glass": _glass, "texture": _texture, "wood": _wood, "laminate": _wood, "wood_floor": _wood,
            "tiles": _tiles}  # any other family: _noise_family


def is_glass(mat: bpy.types.Material) -> bool:
    """Imported materials that stand for glass: transparent, or named so."""
    if "glass" in mat.name.lower():
        return True
    if mat.use_nodes:
        p = mat.node_tree.nodes.get("Principled BSDF")
        if p is not None and not p.inputs["Alpha"].is_linked and p.inputs["Alpha"].default_value < 0.99:
            return True
    return False
