"""argparse types of the command lines (datagen's, and the benchmarks'): a bad count or fraction is
argparse's one-line usage error (exit 2), never a value that slices, divides or validates wrong later;
and the checks of an input or output path that come before a command's work."""
from __future__ import annotations

import argparse
from pathlib import Path


class UsageError(ValueError):
    """A command's input is missing or of the wrong kind; printed as one line, exit code 2."""


def file_out(out: str, example: str, suffixes: tuple[str, ...] = ()) -> None:
    """An --out that names a file, checked before the work rather than after it: a folder, or a
    format its writer lacks, failed once every model was indexed or rendered."""
    p = Path(out)
    if p.is_dir():
        raise UsageError(f"--out {out}: a folder; give the file's name ({example})")
    if suffixes and p.suffix.lower() not in suffixes:
        raise UsageError(f"--out {out}: expected a {' or '.join(suffixes)} file ({example})")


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
