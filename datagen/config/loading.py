"""Loading a config: a YAML file, then dotted overrides (``key.sub=value``), validated.

A config error is one line naming the key, the value given and what is allowed, so a
user can fix a 300-line config without reading a traceback.
"""
from __future__ import annotations

import json
from pathlib import Path

from pydantic import ValidationError

from ..settings import ConfigError, apply_override, read_mapping
from .dataset import Config


def _format_error(err: ValidationError) -> str:
    e = err.errors()[0]
    key = ".".join(str(p) for p in e["loc"]) or "<root>"
    value = e.get("input")
    msg = e["msg"].removeprefix("Value error, ")
    if e["type"] == "extra_forbidden":
        return f"config error: unknown key '{key}' (value {value!r}); check the spelling against configs/paper.yaml"
    if e["type"] == "missing":
        return f"config error: missing key '{key}'"
    if not e["loc"]:  # a check across sections: its message names the keys (the input is the whole config)
        return f"config error: {msg}"
    shown = json.dumps(value) if isinstance(value, (int, float, str, list, bool, type(None))) else repr(value)
    return f"config error: {key} = {shown}: {msg}"


def load_config(path: str | Path | None = None, overrides: list[str] | tuple = (), data: dict | None = None) -> Config:
    """Load and validate a config; raise ConfigError with a one-line message."""
    if data is None:
        data = read_mapping(path) if path is not None else {}
    data = json.loads(json.dumps(data))
    for o in overrides:
        apply_override(data, o)
    try:
        return Config.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_format_error(e)) from None
