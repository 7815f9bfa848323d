"""argparse types of the command lines (datagen's, and the benchmarks'): a bad count or fraction is
argparse's one-line usage error (exit 2), never a value that slices, divides or validates wrong later."""
from __future__ import annotations

import argparse


def at_least(minimum: int):
    """An argparse type: an integer of at least ``minimum``, else argparse's one-line usage error."""
    def parse(text: str) -> int:
        if not text.lstrip("-").isdigit() or int(text) < minimum:
            raise argparse.ArgumentTypeError(f"{text!r}: expected an integer of at least {minimum}")
        return int(text)
    return parse


def fraction(text: str) -> float:
    """An argparse type: a number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a number in [0, 1]")
    return value
