"""Deterministic, disjoint trainval/test splits of named files (texture sets, HDR maps).

A name's split depends on nothing but the name (a hash), so adding files to a folder never
moves the others, and every user of the same files gets the same split.
"""
from __future__ import annotations

import hashlib


def split_of(name: str, test_fraction: float = 0.2) -> str:
    h = int(hashlib.sha256(name.encode()).hexdigest()[:8], 16) / 0xFFFFFFFF
    return "test" if h < test_fraction else "trainval"
