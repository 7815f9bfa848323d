"""The shape rules of docs/ARCHITECTURE.md, checked on the source of ``datagen`` and ``refmodel``.

    .venv/bin/python scripts/structure_rules.py

- no function longer than 80 lines, but the argparse builders (``LONG_ALLOWED``);
- no function with more than 7 positional parameters (``self``/``cls`` not counted): an
  object, or keyword-only arguments;
- the box corner table (the signs in binary xyz order) built in one place only, datagen.io,
  and box corners computed by at most two functions, NumPy's ``box_corners`` there and torch's
  ``corners`` in refmodel/boxes.py, which takes its table from datagen.io.
"""
from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("datagen", "refmodel")
MAX_LINES, MAX_POSITIONAL = 80, 7
LONG_ALLOWED = {"datagen/cli/main.py:build_parser", "refmodel/cli.py:build_parser"}
TABLE = re.compile(r">>\s*2\)\s*&\s*1")  # (k >> 2) & 1: the x bit of corner k
TABLE_HOME = "datagen/io.py"
CORNER_FUNCTIONS = {"datagen/io.py:box_corners", "refmodel/boxes.py:corners"}


def _functions(root: Path):
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            rel = f.relative_to(root).as_posix()
            tree = ast.parse(f.read_text(), rel)
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    yield rel, node, f


def violations(root: Path = REPO) -> list[str]:
    out = []
    for rel, node, _ in _functions(root):
        where = f"{rel}:{node.lineno} {node.name}"
        lines = node.end_lineno - node.lineno + 1
        if lines > MAX_LINES and f"{rel}:{node.name}" not in LONG_ALLOWED:
            out.append(f"{where}: {lines} lines (more than {MAX_LINES}): name its steps")
        args = node.args
        positional = [a.arg for a in args.posonlyargs + args.args if a.arg not in ("self", "cls")]
        if len(positional) > MAX_POSITIONAL:
            out.append(f"{where}: {len(positional)} positional parameters (more than {MAX_POSITIONAL}): an object or "
                       "keyword-only arguments")
        uses_table = any(isinstance(n, ast.Name) and n.id in ("SIGNS", "BOX_CORNER_SIGNS") for n in ast.walk(node))
        if uses_table and f"{rel}:{node.name}" not in CORNER_FUNCTIONS:
            out.append(f"{where}: box corners computed again (datagen.io.box_corners, refmodel.boxes.corners)")
    for pkg in PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            rel = f.relative_to(root).as_posix()
            if rel != TABLE_HOME and TABLE.search(f.read_text()):
                out.append(f"{rel}: a second definition of the box corner table (it lives in {TABLE_HOME})")
    boxes = root / "refmodel" / "boxes.py"
    if boxes.exists() and "BOX_CORNER_SIGNS" not in boxes.read_text():
        out.append("refmodel/boxes.py: torch's corners do not take their table from datagen.io.BOX_CORNER_SIGNS")
    return out


if __name__ == "__main__":
    found = violations()
    print("\n".join(found) or "no violations")
    sys.exit(1 if found else 0)
