"""Model, data, loss and training settings: YAML validated into typed models.

A config error is one line naming the key, the value and what is allowed (exit code 2 on
the command line). Every size of the network is here; configs/model/*.yaml set them.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

# A config's YAML file and its key.sub=value overrides are read as the generator reads its own. The
# category and joint-type heads number the dataset's vocabulary in its order (the joint head's
# fourth class: "not a part").
from datagen.io import CATEGORIES, ConfigError, apply_override, read_mapping  # noqa: F401 (CATEGORIES: for refmodel)
from datagen.io import FRAME_JOINT_TYPES as JOINT_TYPES  # noqa: F401 (for refmodel)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class AugmentConfig(_Strict):
    depth_noise: bool = True
    gamma_shape: float = Field(1000.0, gt=0, description="Dex-Net multiplicative noise, Gamma(k, 1/k)")
    gp_sigma: float = Field(0.005, ge=0, description="Dex-Net correlated noise, metres")
    gp_rescale: float = Field(4.0, ge=1, description="pixels per noise-grid cell")
    scale: float = Field(0.15, ge=0, lt=1, description="uniform scaling within +-scale")
    rotate_deg: float = Field(30.0, ge=0, le=180, description="rotation about the floor normal within +-rotate_deg")
    color: bool = True
    mask_noise: bool = True


MASK_SOURCES = {"predicted": "predicted mask (segmentation model, the paper's 'Ours')",
                "none": "no mask (the paper's 'Ours-BG')",
                "gt": "upper bound (GT mask)"}


class DataConfig(_Strict):
    points: int = Field(32768, ge=64, le=2**20, description=(
        "N_P: points lifted from the RGBD frame (at most 2^20, about a million: 10^8 ran for minutes before its first step)"))
    mask: Literal["predicted", "none", "gt"] = Field("predicted", description=(
        "the test cloud's foreground: the segmentation model's mask ('Ours'), every valid depth pixel ('Ours-BG'), "
        "or the segmentation model's target, every object pixel (an upper bound, never the paper's row); training "
        "lifts that target, noised, for predicted and gt, the whole frame for none"))
    depth: Literal["exact", "sensor"] = Field("exact", description=(
        "the depth lifted and fed to the segmentation model: the render's exact depth.exr, or depth_sensor.exr "
        "(datasets generated with sensor.kind: stereo, docs/SENSOR.md); the labels are the same either way"))
    occupancy_points: int = Field(128, ge=4, description="occupancy samples per part, drawn on the fly")
    shape_points: int = Field(512, ge=8, description="input points per part for the shape decoder")
    workers: int = Field(0, ge=0, le=64)
    augment: AugmentConfig = AugmentConfig()

    @model_validator(mode="before")
    @classmethod
    def _foreground_mask(cls, d):
        """Configs (and checkpoints) from before ``mask``: foreground_mask true was the GT mask."""
        if isinstance(d, dict) and "foreground_mask" in d:
            d = dict(d)
            d.setdefault("mask", "gt" if d.pop("foreground_mask") else "none")
        return d


class ModelConfig(_Strict):
    preenc_points: int = Field(2048, ge=16)
    preenc_radius: float = Field(0.2, gt=0)
    preenc_nsample: int = Field(64, ge=1)
    enc_dim: int = Field(256, ge=8)
    enc_heads: int = Field(4, ge=1)
    enc_ffn: int = Field(128, ge=8)
    enc_layers: int = Field(3, ge=1)
    enc_dropout: float = Field(0.1, ge=0, lt=1)
    mask_radius: list[float] = Field(default_factory=lambda: [0.16, 0.64, 1.44], description="per encoder layer, metres")
    interim_points: int = Field(1024, ge=8, description="points after the second set abstraction")
    interim_radius: float = Field(0.4, gt=0)
    interim_nsample: int = Field(32, ge=1)
    dec_dim: int = Field(256, ge=8)
    dec_heads: int = Field(4, ge=1)
    dec_ffn: int = Field(256, ge=8)
    dec_layers: int = Field(6, ge=1, description="N_D")
    refiner_layers: int = Field(2, ge=0, description="N_R")
    dec_dropout: float = Field(0.1, ge=0, lt=1)
    attention_dropout: Optional[float] = Field(None, ge=0, lt=1, description=(
        "dropout of the attention weights in encoder and decoder; unset: each layer's own dropout, as 3DETR. On a "
        "CPU the random mask over every (query, key) pair costs more than the attention itself"))
    queries: int = Field(128, ge=1, description="N_q in training")
    mlp_dropout: float = Field(0.3, ge=0, lt=1)
    fourier_scale: float = Field(1.0, gt=0)
    shape_dim: int = Field(128, ge=1, description="D_h, the part shape feature")
    embed_dim: int = Field(32, ge=1, description="D_z, the part-to-instance embedding")
    plane_resolution: int = Field(64, ge=4)
    unet_filters: int = Field(16, ge=1, description="first U-Net width (16, 32, 64 for depth 3)")
    unet_depth: int = Field(3, ge=1)
    point_hidden: int = Field(128, ge=4, description="local point encoder width")
    point_blocks: int = Field(5, ge=1)
    c_dim: int = Field(32, ge=1, description="plane feature channels")
    decoder_hidden: int = Field(128, ge=4)
    decoder_layers: int = Field(4, ge=1)
    plane_padding: float = Field(0.1, ge=0)
    query_init: Literal["zeros", "encoder"] = Field("zeros", description=(
        "the decoder's initial query features: zeros (3DETR, the paper) or, not the paper's, the encoder's feature at "
        "the query's point (docs/REFMODEL.md)"))
    point_features: Literal["rgb", "rgb+normal"] = Field("rgb", description=(
        "what each input point carries besides its position: its colour (the paper's), or, not the paper's, its colour "
        "and the depth image's surface normal there (docs/REFMODEL.md)"))

    @property
    def in_features(self) -> int:
        return 6 if self.point_features == "rgb+normal" else 3


# the criterion's terms by their logged names (criterion.py): a part's, the same before the refiner, the rest
PART_TERMS = ("corners_rot", "corners_center", "corners_size", "rotation", "state", "state_max", "axis", "origin")
LOSS_TERMS = (*PART_TERMS, "category", *(f"unrefined_{t}" for t in PART_TERMS), "type", "instance", "occupancy")


class LossConfig(_Strict):
    match_weights: tuple[float, float, float, float] = (8.0, 10.0, 1.0, 5.0)
    background_weight: float = Field(0.1, ge=0, description="cross-entropy weight of 'not a part' (DETR's eos_coef)")
    intra_weight: float = Field(0.1, ge=0, description="lambda_intra of the instance loss")
    embed_margin: float = Field(0.5, gt=0, description="tau'_z; grouping uses tau_z = 2 tau'_z")
    weights: dict[str, Annotated[float, Field(ge=0)]] = Field(default_factory=dict, description=(
        "a term's weight in the total where not 1 (the paper's: all 1), by its logged name: category, rotation, "
        "instance, ...; the log keeps each term unweighted"))

    @field_validator("weights")
    @classmethod
    def _known_terms(cls, v):
        unknown = sorted(set(v) - set(LOSS_TERMS))
        if unknown:
            raise ValueError(f"unknown loss terms {unknown}; the terms are {', '.join(LOSS_TERMS)}")
        return v


class TrainConfig(_Strict):
    batch: int = Field(26, ge=1)
    epochs: int = Field(500, ge=1)
    max_steps: Optional[int] = Field(None, ge=1, description="stop after this many steps (overrides epochs)")
    lr: float = Field(9e-4, gt=0)
    min_lr: float = Field(1e-6, ge=0)
    warmup_epochs: float = Field(9.0, ge=0)
    warmup_steps: Optional[int] = Field(None, ge=0, description=(
        "warm-up length in steps, whatever the number of frames (overrides warmup_epochs)"))
    weight_decay: float = Field(0.1, ge=0)
    grad_clip: float = Field(0.1, gt=0)
    amp: Literal["auto", "on", "off"] = "auto"
    device: Literal["auto", "cpu", "cuda"] = "auto"
    checkpoint_every: int = Field(500, ge=1, description="steps")
    snapshots: tuple[Annotated[int, Field(ge=1)], ...] = Field((), description=(
        "steps whose checkpoint is also kept, as checkpoint-STEP.pt beside checkpoint.pt: the points of a "
        "learning curve (of this schedule: the learning rate there is not yet at its floor)"))
    pause_at: Optional[int] = Field(None, ge=1, description=(
        "stop after this step, its checkpoint written, the schedule still the whole run's (max_steps): "
        "--resume goes on from there as if never stopped"))
    log_every: int = Field(10, ge=1, description="steps")
    frames: Optional[int] = Field(None, ge=1, description="train on the first N frames only (overfit checks)")
    split: str = Field("train", description=(
        "frames to train on: train (train.txt), trainval, val, test, or the path of a frame list in train.txt's "
        "format (a .txt file; scripts/fitness.py trains its sizes on stratified lists)"))
    accumulate: int = Field(1, ge=1, le=1024, description=(
        "micro-batches per optimizer step: a step sees batch x processes (torchrun) x accumulate frames"))

    @field_validator("amp", mode="before")
    @classmethod
    def _amp(cls, v):
        """YAML reads on / off (``train.amp=off``) as booleans."""
        return {True: "on", False: "off"}.get(v, v) if isinstance(v, bool) else v


class InferConfig(_Strict):
    queries: int = Field(512, ge=1, description="N_q at test time")
    runs: int = Field(10, ge=1, description="N_Q, query oversampling runs")
    iou_threshold: float = Field(0.25, ge=0, le=1, description="tau_IoU of both NMS steps")
    objectness_threshold: float = Field(0.25, ge=0, le=1, description="tau_obj (and tau_obj_final)")
    kiou_threshold: float = Field(0.5, ge=0, le=1, description="tau_kIoU of part fusion")
    scaled_threshold: float = Field(0.1, ge=0, le=1, description="tau_scaled")
    fusion_rounds: int = Field(3, ge=1, description="tau_count")
    group_threshold: Optional[float] = Field(None, gt=0, description="tau_z; default 2 x loss.embed_margin")
    mesh_resolution: int = Field(64, ge=8)
    iso_level: float = Field(0.3775, gt=0, lt=1, description="sigmoid(-0.5)")
    part_faces: int = Field(5000, ge=100)
    instance_faces: int = Field(10000, ge=100)
    fusion: bool = Field(True, description="query oversampling + kIoU NMS + part fusion (KPF); off: one run, box NMS")


class SegmentConfig(_Strict):
    """The foreground segmentation model (refmodel/segment.py): DeepLabV3+ on RGB + depth."""

    encoder: Literal["resnext50_32x4d", "resnet18"] = "resnext50_32x4d"
    width: int = Field(64, ge=4, description="the encoder's stem width (64 in ResNeXt50 and ResNet-18)")
    decoder_channels: int = Field(256, ge=4)
    highres_channels: int = Field(48, ge=1, description="channels the stride-4 features are reduced to")
    atrous_rates: tuple[int, int, int] = (12, 24, 36)
    aspp_dropout: float = Field(0.5, ge=0, lt=1)
    depth_max: float = Field(10.0, gt=0, description="metres: the depth channel is depth / depth_max, clipped to 1")
    image_scale: float = Field(1.0, gt=0, le=1, description="the frame is resized by this before the network")
    threshold: float = Field(0.5, gt=0, lt=1, description="foreground probability")
    flip: bool = Field(True, description="random horizontal flips in training")
    train: TrainConfig = TrainConfig(grad_clip=1.0, warmup_epochs=1.0, weight_decay=1e-4)


class RefConfig(_Strict):
    name: str = "model"
    seed: int = Field(0, ge=0)
    data: DataConfig = DataConfig()
    model: ModelConfig = ModelConfig()
    loss: LossConfig = LossConfig()
    train: TrainConfig = TrainConfig()
    infer: InferConfig = InferConfig()
    segment: SegmentConfig = SegmentConfig()


def _format(err: ValidationError) -> str:
    e = err.errors()[0]
    key = ".".join(str(p) for p in e["loc"]) or "<root>"
    if e["type"] == "extra_forbidden":
        return f"config error: unknown key '{key}'; check the spelling against configs/model/paper.yaml"
    return f"config error: {key} = {json.dumps(e.get('input'), default=str)}: {e['msg'].removeprefix('Value error, ')}"


def with_overrides(cfg: RefConfig, overrides=()) -> RefConfig:
    """A copy of ``cfg`` with ``key.sub=value`` overrides applied (e.g. ``infer.runs=1``)."""
    return _validate(_apply(json.loads(cfg.model_dump_json()), overrides))


def _apply(data: dict, overrides) -> dict:
    for o in overrides:
        apply_override(data, o)
    return data


def _validate(data: dict) -> RefConfig:
    try:
        return RefConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_format(e)) from None


def validate_config(data: dict) -> RefConfig:
    """A config from a plain dict (a checkpoint's), or ConfigError with one line."""
    return _validate(data)


def load_ref_config(path: str | Path | None, overrides=()) -> RefConfig:
    return _validate(_apply(read_mapping(path) if path is not None else {}, overrides))
