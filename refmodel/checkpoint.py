"""A run's checkpoint: written atomically, read as tensors and plain data only
(``weights_only=True``: a file from elsewhere can never run code), and every way it can be
unusable as one ``CheckpointError`` line. Torch is imported where a checkpoint is read or
written, so the commands that only name this error (``refmodel eval``) start without it.
"""
from __future__ import annotations

import json
import os
import pickle
import warnings
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torch import nn

    from .config import RefConfig


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, truncated, not ours, or of another model."""


def save_checkpoint(path: Path, **state) -> None:
    import torch

    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def snapshot_path(checkpoint: Path, step: int) -> Path:
    """Where ``train.snapshots`` keeps a step's checkpoint: checkpoint-6000.pt beside checkpoint.pt."""
    return checkpoint.with_name(f"{checkpoint.stem}-{step}{checkpoint.suffix}")


def read_checkpoint(path: str | Path, device="cpu") -> dict:
    """A checkpoint's tensors and plain data (``weights_only``: a pickled object is refused, never
    run), or one line saying why it cannot be read."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    with path.open("rb") as f:
        pickled = f.read(1) == b"\x80"  # torch's legacy format: a pickle, protocol 2 or later
    if not (zipfile.is_zipfile(path) or pickled):  # torch reads other bytes as pickle opcodes: "could run code"
        raise CheckpointError(f"checkpoint {path}: truncated or not a checkpoint (not the zip archive torch.save "
                              "writes)")
    try:
        with warnings.catch_warnings():  # torch's notes on odd files; the one line below says what is wrong
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else e.__class__.__name__
        raise CheckpointError(f"checkpoint {path}: refused, it holds more than tensors and plain data and could run "
                              f"code ({first[:160]})") from None
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: truncated or not a checkpoint ({e.__class__.__name__}: "
                              f"{str(e).splitlines()[0][:160] if str(e) else ''})") from None
    if not isinstance(state, dict) or not {"model", "config"} <= set(state):
        raise CheckpointError(f"checkpoint {path}: not a refmodel checkpoint (no 'model' and 'config' entries)")
    return state


def checkpoint_config(state: dict, path: Path) -> RefConfig:
    from .config import ConfigError, validate_config

    try:
        return validate_config(state["config"])
    except ConfigError as e:
        raise CheckpointError(f"checkpoint {path}: its {str(e).removeprefix('config error: ')}") from None


def restore(module: nn.Module, weights: dict, path: Path, what: str) -> None:
    """The weights into ``module`` (a ``what``: "detector", "segmentation model"), or one line: a
    checkpoint that shares no weight with it is the other command's."""
    if isinstance(weights, dict) and weights and not set(weights) & set(module.state_dict()):
        raise CheckpointError(f"checkpoint {path}: not a {what}'s (none of its weights is one; refmodel train "
                              "writes a detector's checkpoint, train-seg a segmentation model's)")
    try:
        module.load_state_dict(weights)
    except (RuntimeError, TypeError, AttributeError) as e:
        raise CheckpointError(f"checkpoint {path}: its weights do not fit the model "
                              f"({str(e).strip().splitlines()[-1].strip()[:200]})") from None


def same_architecture(saved: dict, given: dict, path: Path, section: str) -> None:
    """A resumed run's model must be the checkpoint's: one line naming the first key that differs."""
    for k in given:
        if saved.get(k) != given[k]:
            raise CheckpointError(f"checkpoint {path} holds another model ({section}.{k}: {json.dumps(saved.get(k))} "
                                  f"in the checkpoint, {json.dumps(given[k])} given)")
