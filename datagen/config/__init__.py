"""Configuration: YAML files validated into typed models (docs/FORMAT.md, configs/paper.yaml).

``sections`` holds a model a YAML section, ``dataset`` the whole config and what a dataset
records of it, ``loading`` the file and its overrides; every name is taken from here.
"""
from .dataset import (MAX_STATES, PATH_KEYS, RECORDED_DEFAULTS, SILENT_DEFAULTS, Config, as_recorded,
                      first_difference, without_runtime_keys)
from ..settings import ConfigError
from .loading import load_config
from .sections import (DEFAULT_SIZES, RENDER_RUNTIME_KEYS, RUNTIME_KEYS, AssetsConfig, AugmentConfig, CameraConfig,
                       CategoryRule, FreezeConfig, LightingConfig, MaterialsConfig, ProceduralConfig,
                       Range, RenderConfig, RoomConfig, SceneConfig, ShapeConfig, SizeRange, SplitConfig,
                       VisibilityConfig)
