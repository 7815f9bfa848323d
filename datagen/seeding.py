"""Random streams derived from one global seed.

Every random decision draws from a stream keyed by *what* it is for (split, scene,
attempt, frame, purpose), never by the order work is done in, so a scene is the same
whatever the number of workers or the order they run in.
"""
from __future__ import annotations

import hashlib

import numpy as np

SPLIT_KEYS = {"trainval": 0, "test": 1}

PURPOSES = {
    "scene": 0,
    "camera": 1,
    "materials": 2,
    "lighting": 3,
    "frame": 4,
    "assets": 5,
    "shape": 6,
    "states": 7,  # later joint states (config states): apart from the scene stream, so state 0 is as before
}


def stable_int(text: str) -> int:
    """A 32-bit integer from a string, the same on every machine and Python run."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def seed_sequence(seed: int, *keys: int | str) -> np.random.SeedSequence:
    spawn_key = tuple(k if isinstance(k, int) else stable_int(k) for k in keys)
    return np.random.SeedSequence(seed, spawn_key=spawn_key)


def rng(seed: int, *keys: int | str) -> np.random.Generator:
    return np.random.default_rng(seed_sequence(seed, *keys))


def scene_rng(seed: int, split: str, scene_index: int, attempt: int, purpose: str) -> np.random.Generator:
    return rng(seed, SPLIT_KEYS[split], scene_index, attempt, PURPOSES[purpose])


def frame_seed(seed: int, split: str, scene_index: int, frame_index: int) -> int:
    """The Cycles seed of a frame (a non-negative 31-bit integer)."""
    ss = seed_sequence(seed, SPLIT_KEYS[split], scene_index, PURPOSES["frame"], frame_index)
    return int(ss.generate_state(1, dtype=np.uint32)[0] & 0x7FFFFFFF)
