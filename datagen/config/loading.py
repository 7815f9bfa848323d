"""Loading a config: a YAML file, then dotted overrides (``key.sub=value``), validated.

A config error is one line naming the key, the value given and what is allowed, so a
user can fix a 300-line config without reading a traceback.
"""
from __future__ import annotations

import json
from pathlib import Path

import yaml
from pydantic import ValidationError

from .dataset import Config
from .sections import ConfigError


def _format_error(err: ValidationError) -> str:
    e = err.errors()[0]
    key = ".".join(str(p) for p in e["loc"]) or "<root>"
    value = e.get("input")
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        return f"config error: unknown key '{key}' (value {value!r}); check the spelling against configs/paper.yaml"
    if e["type"] == "missing":
        return f"config error: missing key '{key}'"
    shown = json.dumps(value) if isinstance(value, (int, float, str, list, bool, type(None))) else repr(value)
    return f"config error: {key} = {shown}: {msg}"


def parse_value(text: str):
    """A dotted override's value, read as YAML so `3`, `0.5`, `true`, `[1, 2]` get their types."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def apply_override(data: dict, dotted: str) -> None:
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


def load_config(path: str | Path | None = None, overrides: list[str] | tuple = (), data: dict | None = None) -> Config:
    """Load and validate a config; raise ConfigError with a one-line message."""
    if data is None:
        data = {}
        if path is not None:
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
                loaded = {}
            if not isinstance(loaded, dict):
                raise ConfigError(f"config error: {p}: top level must be a mapping")
            data = loaded
    data = json.loads(json.dumps(data))
    for o in overrides:
        apply_override(data, o)
    try:
        return Config.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_format_error(e)) from None
