"""Compare two dataset folders file by file: byte-identical, or how far apart.

    .venv/bin/python scripts/compare_datasets.py A B

Prints how many files are byte-identical; for the others, whether they are JSON whose
numbers differ by at most a relative tolerance (and the largest difference), or images
and arrays that differ. Exits 0 when every file is identical or within tolerance.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

from datagen.layout import is_dataset


def files(root: Path) -> dict[str, Path]:
    return {p.relative_to(root).as_posix(): p for p in sorted(root.rglob("*")) if p.is_file()}


def json_diff(a, b, path="") -> tuple[list[str], float]:
    """Structural differences (non-numeric) and the largest difference of numbers (relative
    for numbers above 1 in magnitude, absolute below)."""
    if isinstance(a, bool) or isinstance(b, bool) or not isinstance(a, (int, float)) or not isinstance(b, (int, float)):
        if type(a) is not type(b):
            return [f"{path}: {a!r} != {b!r}"], 0.0
        if isinstance(a, dict):
            if a.keys() != b.keys():
                return [f"{path}: keys {sorted(a)} != {sorted(b)}"], 0.0
            out, worst = [], 0.0
            for k in a:
                o, w = json_diff(a[k], b[k], f"{path}.{k}")
                out += o
                worst = max(worst, w)
            return out, worst
        if isinstance(a, list):
            if len(a) != len(b):
                return [f"{path}: length {len(a)} != {len(b)}"], 0.0
            out, worst = [], 0.0
            for k, (x, y) in enumerate(zip(a, b)):
                o, w = json_diff(x, y, f"{path}[{k}]")
                out += o
                worst = max(worst, w)
            return out, worst
        return ([] if a == b else [f"{path}: {a!r} != {b!r}"]), 0.0
    return [], abs(a - b) / max(abs(a), abs(b), 1.0)  # relative above 1, absolute below


def compare(a: Path, b: Path, rtol: float) -> int:
    fa, fb = files(a), files(b)
    only = sorted(set(fa) ^ set(fb))
    same, close, worst, bad = 0, [], 0.0, []
    for rel in sorted(set(fa) & set(fb)):
        da, db = fa[rel].read_bytes(), fb[rel].read_bytes()
        if hashlib.sha256(da).digest() == hashlib.sha256(db).digest():
            same += 1
            continue
        if rel.endswith(".json"):
            diffs, w = json_diff(json.loads(da), json.loads(db))
            if not diffs and w <= rtol:
                close.append(rel)
                worst = max(worst, w)
                continue
            bad.append(f"{rel}: {diffs[:3] or f'numbers differ by up to {w:.3g}'}")
        else:
            bad.append(f"{rel}: bytes differ")
    print(f"{len(fa)} files in {a}, {len(fb)} in {b}: {same} byte-identical")
    if close:
        print(f"{len(close)} JSON files differ only in numbers, by at most {worst:.3g} (<= {rtol:g}):")
        for rel in close:
            print(f"  {rel}")
    for rel in only:
        print(f"only in {'A' if rel in fa else 'B'}: {rel}")
    for line in bad:
        print(f"DIFFERENT {line}")
    return 0 if not bad and not only else 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--rtol", type=float, default=1e-12,
                   help="largest difference of numbers in JSON (relative above 1, absolute below)")
    args = p.parse_args(argv)
    for d in (args.a, args.b):  # a mistyped folder read as an empty dataset: every file "only in" the other
        if not is_dataset(d):
            p.error(f"{d}: not a dataset folder (dataset.json is missing)")
    return compare(args.a, args.b, args.rtol)


if __name__ == "__main__":
    sys.exit(main())
