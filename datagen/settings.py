"""A YAML file of settings and its dotted overrides (``key.sub=value``), read into a plain mapping
for a config model to validate: the generator's (``datagen.config``) and the reference model's
(``refmodel.config``, through ``datagen.io``). Every error is one line naming the file or the
override, a ``ConfigError``.
"""
from __future__ import annotations

from pathlib import Path

import yaml


class ConfigError(ValueError):
    """A config value is missing, unknown, mistyped or out of range."""


def read_mapping(path: str | Path) -> dict:
    """The YAML file's top-level mapping ({} for an empty file)."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"config error: file {str(p)!r} does not exist")
    try:
        loaded = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"config error: {p}: not valid YAML ({e.__class__.__name__})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"config error: {p}: not UTF-8 text") from None
    except OSError as e:
        raise ConfigError(f"config error: {p}: cannot be read ({e.strerror})") from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise ConfigError(f"config error: {p}: top level must be a mapping")
    return loaded


def parse_value(text: str):
    """An override's value read as YAML (`3`, `0.5`, `true`, `[1, 2]` get their types); text that
    is not YAML stays a string, for validation to name the key it does not fit."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def apply_override(data: dict, dotted: str) -> None:
    """Set ``key.sub=value`` in ``data`` in place, making the sections it names (or that are null)."""
    if "=" not in dotted:
        raise ConfigError(f"config error: override {dotted!r} is not of the form key.sub=value")
    key, raw = dotted.split("=", 1)
    parts = key.strip().split(".")
    node = data
    for p in parts[:-1]:
        if p not in node or node[p] is None:
            node[p] = {}
        if not isinstance(node[p], dict):
            raise ConfigError(f"config error: override {key!r}: '{p}' is not a section")
        node = node[p]
    node[parts[-1]] = parse_value(raw)
