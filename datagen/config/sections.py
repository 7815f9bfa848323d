"""The config's sections: one strict pydantic model a YAML section (splits, assets, scene, ...).

Unknown keys are errors, and each range or table is checked where it is declared, so
``loading`` can turn pydantic's first complaint into one line naming the key.
"""
from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from ..categories import CATEGORIES, JOINT_TYPES, PART_COUNT_RANGE
from ..layout import SPLITS


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


Range = tuple[float, float]


def _check_range(v, lo=None, hi=None):
    a, b = v
    if a > b:
        raise ValueError(f"range must be [min, max] with min <= max, got [{a}, {b}]")
    if lo is not None and a < lo:
        raise ValueError(f"values must be >= {lo}")
    if hi is not None and b > hi:
        raise ValueError(f"values must be <= {hi}")
    return v


def _known_categories(names) -> None:
    bad = [c for c in names if c not in CATEGORIES]
    if bad:
        raise ValueError(f"unknown categories {bad}; allowed: {list(CATEGORIES)}")


def _every_category(v: dict, what: str) -> dict:
    """A per-category table must name known categories, and all of them."""
    _known_categories(v)
    missing = [c for c in CATEGORIES if c not in v]
    if missing:
        raise ValueError(f"{what} missing for {missing}")
    return v


# Keys that change how a run runs, never a file it writes (docs/FORMAT.md): a resumed run or a
# merged shard may differ in them from the rest of its dataset.
RUNTIME_KEYS = ("workers", "cache_dir", "render.device", "render.threads")
RENDER_RUNTIME_KEYS = tuple(k.split(".", 1)[1] for k in RUNTIME_KEYS if k.startswith("render."))


class SplitConfig(_Strict):
    scenes: int = Field(4, ge=0, description="scenes to generate in this split")
    train_frames: Optional[int] = Field(
        None, ge=0, description="trainval only: frames sampled into train.txt (the paper: 20,000), the rest go to "
                                "val.txt; unset: every trainval frame trains")
    cameras: Optional[int] = Field(None, ge=1, le=10, description="cameras a scene; unset: camera.per_scene")


class FreezeConfig(_Strict):
    """Which joints are frozen into their parent part (SPEC.md section 2)."""

    # measured on the 20 fixtures (docs/DECISIONS.md): dishwasher racks are labelled 'shelf'
    labels: list[str] = Field(
        default_factory=lambda: ["knob", "button", "wheel", "rotation_tray", "translation_tray", "caster", "shelf"]
    )
    continuous: bool = True
    min_size: float = Field(0.0, ge=0.0, description="freeze parts whose largest side is below this (metres)")


def _count_range(v: tuple[int, int]) -> tuple[int, int]:
    if not 1 <= v[0] <= v[1]:
        raise ValueError("must satisfy 1 <= min <= max")
    return v


CountRange = Annotated[tuple[int, int], AfterValidator(_count_range)]  # [min, max] of a count, min at least 1


class CategoryRule(_Strict):
    """What a real model of a category may keep (the paper's dataset table)."""

    joint_types: list[Literal["revolute", "prismatic"]]
    parts: CountRange = Field(description="articulated parts after freezing: [min, max]")


def _default_rules() -> dict:
    return {c: CategoryRule(joint_types=list(JOINT_TYPES[c]), parts=PART_COUNT_RANGE[c]) for c in CATEGORIES}


class ProceduralConfig(_Strict):
    per_category: int = Field(10, ge=1, le=10000)
    seed: int = Field(0, ge=0)


class AssetsConfig(_Strict):
    source: Literal["procedural", "partnet", "manifest"] = "procedural"
    partnet_dir: Optional[str] = None
    manifest: Optional[str] = None
    reference: Optional[str] = Field(None, description="a manifest of known ids whose split (and hand-set yaws) "
                                                       "a partnet source keeps: assets_manifest/partnet_mobility.json")
    procedural: ProceduralConfig = ProceduralConfig()
    categories: list[str] = Field(default_factory=lambda: list(CATEGORIES))
    test_fraction: float = Field(0.2, gt=0.0, lt=1.0)
    freeze: FreezeConfig = FreezeConfig()
    rules: dict[str, CategoryRule] = Field(default_factory=_default_rules)

    @field_validator("rules")
    @classmethod
    def _rules(cls, v):
        return _every_category(v, "rules")

    @field_validator("categories")
    @classmethod
    def _known(cls, v):
        _known_categories(v)
        if not v:
            raise ValueError("at least one category is needed")
        return v


class SizeRange(_Strict):
    width: Range
    height: Range
    depth: Range

    @field_validator("width", "height", "depth")
    @classmethod
    def _pos(cls, v):
        return _check_range(v, lo=0.01, hi=10.0)


# Real-world outer dimensions (x width, y height, z depth), metres. Sources: manufacturers'
# spec sheets for appliances (dishwashers 18/24 in wide, 34 in tall; front-load washers
# 27 in wide; refrigerators 24-36 in wide; countertop microwaves and ovens), IKEA
# catalogue dimensions for storage furniture, desks and storage boxes, and retail
# listings for safes and kitchen bins.
DEFAULT_SIZES = {
    "dishwasher": {"width": (0.44, 0.65), "height": (0.44, 0.90), "depth": (0.45, 0.65)},
    "trashcan": {"width": (0.22, 0.50), "height": (0.30, 0.80), "depth": (0.22, 0.45)},
    "safe": {"width": (0.30, 0.80), "height": (0.25, 1.50), "depth": (0.30, 0.70)},
    "oven": {"width": (0.40, 0.90), "height": (0.30, 1.00), "depth": (0.35, 0.70)},
    "storage": {"width": (0.40, 1.60), "height": (0.40, 2.00), "depth": (0.30, 0.65)},
    "table": {"width": (0.60, 1.80), "height": (0.45, 0.80), "depth": (0.40, 0.90)},
    "microwave": {"width": (0.40, 0.60), "height": (0.25, 0.40), "depth": (0.30, 0.50)},
    "refrigerator": {"width": (0.50, 0.95), "height": (0.80, 1.90), "depth": (0.55, 0.80)},
    "washing_machine": {"width": (0.55, 0.70), "height": (0.80, 0.95), "depth": (0.45, 0.70)},
    "box": {"width": (0.15, 0.60), "height": (0.10, 0.50), "depth": (0.15, 0.50)},
}


class AugmentConfig(_Strict):
    flip_probability: float = Field(0.5, ge=0.0, le=1.0)
    resize: Literal["proportional", "range", "none"] = Field(
        "proportional", description="proportional: overall size from the category's range, each side ratio changed "
                                    "within 'proportion'; range: every side drawn independently; none")
    proportion: Range = Field((0.8, 1.25), description="allowed change of each side ratio of the model (proportional)")
    sizes: dict[str, SizeRange] = Field(
        default_factory=lambda: {k: SizeRange(**v) for k, v in DEFAULT_SIZES.items()}
    )
    revolute_max_deg: float = Field(135.0, gt=0.0, le=360.0)
    floor_clearance: float = Field(0.0, ge=0.0, le=0.5, description="parts stop this far above the floor (m)")
    sweep_step_deg: float = Field(0.5, gt=0.0, le=10.0)
    max_part_overlap: float = Field(0.01, ge=0.0, le=1.0,
                                    description="two articulated parts may overlap by this share of the smaller one")
    state_tries: int = Field(20, ge=1, le=1000, description="state draws before an instance's parts stay closed")

    @field_validator("proportion")
    @classmethod
    def _prop(cls, v):
        _check_range(v, lo=0.1, hi=10.0)
        if not v[0] <= 1.0 <= v[1]:
            raise ValueError("must hold 1 (the model's own proportions)")
        return v

    @field_validator("sizes")
    @classmethod
    def _cats(cls, v):
        return _every_category(v, "size ranges")


class RoomConfig(_Strict):
    wall_height: Range = (2.5, 3.2)
    margin: Range = (0.6, 2.0)

    @field_validator("wall_height", "margin")
    @classmethod
    def _r(cls, v):
        return _check_range(v, lo=0.0, hi=50.0)


class SceneConfig(_Strict):
    instances: tuple[int, int] = (1, 4)
    yaw_deg: float = Field(90.0, ge=0.0, le=180.0)
    gap: Range = (0.1, 0.8)
    placement_tries: int = Field(200, ge=1, le=100000)
    max_attempts: int = Field(20, ge=1, le=1000, description="scene re-samples before giving up")
    cover: Literal["none", "categories", "models"] = Field(
        "none", description="what the first instance of scene i cycles over, so short runs show every category or model")
    room: RoomConfig = RoomConfig()

    @field_validator("instances")
    @classmethod
    def _inst(cls, v):
        if not (1 <= v[0] <= v[1] <= 4):
            raise ValueError("must satisfy 1 <= min <= max <= 4")
        return v

    @field_validator("gap")
    @classmethod
    def _gap(cls, v):
        return _check_range(v, lo=0.0, hi=10.0)


class CameraConfig(_Strict):
    per_scene: int = Field(3, ge=1, le=10)
    width: int = Field(640, ge=8, le=8192)
    height: int = Field(360, ge=8, le=8192)
    hfov_deg: float = Field(86.64, gt=1.0, lt=179.0)
    sector_deg: float = Field(80.0, ge=0.0, le=180.0)
    distance: Range = (1.0, 3.5)
    height_range: Range = (0.6, 2.2)
    min_distance: float = Field(0.5, ge=0.0, le=10.0)
    target_jitter: float = Field(0.15, ge=0.0, le=2.0)
    roll_deg: float = Field(5.0, ge=0.0, le=45.0)
    hull_probability: float = Field(0.2, ge=0.0, le=1.0, description="share of cameras placed over instance hulls")
    tries: int = Field(40, ge=1, le=10000, description="camera samples per wanted frame")

    @field_validator("distance", "height_range")
    @classmethod
    def _r(cls, v):
        return _check_range(v, lo=0.0, hi=100.0)


class VisibilityConfig(_Strict):
    scale: float = Field(0.5, gt=0.0, le=1.0, description="ray-cast resolution relative to the image")
    border: float = Field(1.0, ge=0.0, le=4.0, description="virtual image margin, in image sizes per side")
    max_occlusion: float = Field(0.5, ge=0.0, le=1.0)
    max_truncation: float = Field(0.25, ge=0.0, le=1.0)
    min_pixels: int = Field(20, ge=0, description="instances with fewer visible pixels are ignored")


class RenderConfig(_Strict):
    samples: int = Field(6, ge=1, le=65536)
    adaptive_threshold: float = Field(0.05, ge=0.0, le=1.0)
    denoise: bool = True
    device: Literal["auto", "cpu", "gpu"] = "auto"
    threads: int = Field(0, ge=0, le=1024, description="0 = all cores")
    depth_mm_png: bool = False
    max_bounces: int = Field(4, ge=0, le=128)
    denoise_guides: bool = Field(True, description="the denoiser also reads albedo and normal passes")
    denoise_prefilter: Literal["none", "fast", "accurate"] = Field("accurate", description="guide pass prefilter")
    light_tree: bool = Field(False, description="Cycles' light tree (one environment and at most one lamp here)")
    caustics: bool = True
    clamp_indirect: float = Field(10.0, ge=0.0, description="clamp of indirect samples (0 = off; Blender's default 10)")
    denoise_quality: Literal["high", "balanced", "fast"] = Field("high", description="OpenImageDenoise's network")
    denoise_prefilter_quality: Optional[Literal["high", "balanced", "fast"]] = Field(None, description=(
        "the network that cleans the guides under the accurate prefilter; unset: the denoiser's own, and "
        "Cycles denoises; set: the render stage denoises the noisy image itself (datagen/render/denoise.py)"))
    diffuse_bounces: int = Field(4, ge=0, le=128)
    glossy_bounces: int = Field(4, ge=0, le=128)
    transmission_bounces: int = Field(12, ge=0, le=128)
    transparent_bounces: int = Field(8, ge=0, le=128)
    path_guiding: bool = Field(False, description="OpenPGL path guiding (CPU only)")
    tile_size: int = Field(2048, ge=8, le=16384)
    persistent_data: bool = Field(True, description="keep the scene's BVH and images between its cameras")
    bvh_spatial_splits: bool = False
    texture_limit: Literal[0, 128, 256, 512, 1024, 2048, 4096, 8192] = Field(
        0, description="largest texture side Cycles keeps (0 = off)")
    world_map_resolution: int = Field(1024, ge=0, le=8192, description=(
        "world importance map width (0 = Cycles' automatic, 4,096 here: 0.8 s a scene on 2 cores, no better)"))
    indirect_detail: bool = Field(True, description=(
        "procedural bump and fine noise octaves also where bounce rays land; off: only camera rays and those "
        "through glass see them: the same quality in less time (docs/RENDER.md)"))
    sampling_pattern: Literal["blue_noise", "tabulated_sobol", "automatic"] = Field(
        "blue_noise", description=("Cycles' sample sequence; blue noise spreads the error over neighbouring pixels, "
                                   "which the denoiser removes better (docs/RENDER.md)"))

    def output_json(self) -> dict:
        """The settings a frame's files depend on (scene.json's ``render``): all but how the
        worker runs (``RUNTIME_KEYS``' render keys, device and threads)."""
        return self.model_dump(exclude=set(RENDER_RUNTIME_KEYS))


def known_splits(names) -> None:
    bad = [k for k in names if k not in SPLITS]
    if bad:
        raise ValueError(f"unknown splits {bad}; allowed: {list(SPLITS)}")


def _split_counts(v: dict) -> dict:
    """A count a split, each at least 1: a pool of none made every scene of its split fail."""
    known_splits(v)
    low = {k: n for k, n in v.items() if n < 1}
    if low:
        raise ValueError(f"every split's count must be at least 1, got {low}")
    return v


# a count a split (a pool of HDR maps or room materials): named splits, each at least 1
SplitCounts = Annotated[dict[str, int], AfterValidator(_split_counts)]


class MaterialsConfig(_Strict):
    library: Optional[str] = None
    randomize_splits: list[str] = Field(default_factory=lambda: ["trainval"])
    room_pool: SplitCounts = Field(default_factory=lambda: {"trainval": 353, "test": 85})
    part_pool: int = Field(2923, ge=1, description="procedural part materials (trainval)")
    per_instance: CountRange = (1, 3)

    @field_validator("randomize_splits")
    @classmethod
    def _splits(cls, v):
        known_splits(v)
        return v


class LightingConfig(_Strict):
    hdr_dir: Optional[str] = None
    pool: SplitCounts = Field(default_factory=lambda: {"trainval": 12, "test": 4})
    resolution: tuple[int, int] = (128, 256)
    strength: Range = (0.6, 1.6)
    interior_light_probability: float = Field(0.5, ge=0.0, le=1.0)

    @field_validator("resolution")
    @classmethod
    def _resolution(cls, v):
        if min(v) < 4:  # a map of 1 x 1 pixels divided by zero
            raise ValueError("must be [height, width], each at least 4 pixels")
        return v

    @field_validator("strength")
    @classmethod
    def _r(cls, v):
        return _check_range(v, lo=0.0, hi=1000.0)


class ShapeConfig(_Strict):
    method: Literal["auto", "flood_fill", "union", "tsdf", "alpha_wrap", "mesh2sdf"] = "auto"
    resolution: int = Field(128, ge=16, le=512)
    faces_per_instance: int = Field(10000, ge=100, le=10_000_000)
    occupancy_points: int = Field(100_000, ge=8, le=10_000_000)
    surface_sigmas: tuple[float, float] = Field((0.1, 0.01), description="near-surface samples' noise along the "
                                                "normal, in the part's normalized box (sides 1): [wide, narrow], each above 0")
    padding: float = Field(0.05, ge=0.0, le=0.5)
    alpha: float = Field(2.0, gt=0.0, le=50.0, description="alpha wrap: largest sealed gap, % of the box diagonal")
    offset: float = Field(0.1, gt=0.0, le=10.0, description="alpha wrap: distance off the surface, % of the diagonal")

    @field_validator("surface_sigmas")
    @classmethod
    def _sigmas(cls, v):
        if min(v) <= 0:
            raise ValueError("each noise scale must be above 0")
        return v
