"""The import rule of docs/ARCHITECTURE.md, checked on the source, and the package graph drawn.

    .venv/bin/python scripts/import_graph.py [--png docs/images/architecture.png]

Every import statement of ``datagen`` and ``refmodel`` (module level or inside a function)
is read with ``ast``. Packages have ranks; a module may import from its own package or
from a package of lower rank, never upwards. There is no import cycle between modules, no
private name (``_x``) is imported from another package, only the render stage imports
Blender, and ``refmodel`` takes nothing of ``datagen`` but ``datagen.io``.
"""
from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# The stages bottom to top; equal ranks may not import each other.
RANKS = {
    "categories": 0, "seeding": 0, "geometry": 0, "mesh": 0, "roots": 0, "fileio": 0, "layout": 0, "colour": 0,
    "native": 0, "faults": 0, "stopping": 0, "sensors": 0, "settings": 0, "config": 1, "io": 2,
    "assets": 3, "articulation": 4, "camera": 5, "visibility": 5, "scene": 6, "sensor": 6.5, "render": 7, "shape": 7,
    "export": 8, "validate": 9, "job": 10, "executors": 11, "record": 12, "pipeline": 13, "merge": 14,
    "report": 15, "formats": 15, "cli": 16, "__main__": 17,
}
ROOT_PACKAGES = ("datagen", "refmodel")
BLENDER = ("bpy", "mathutils")


def modules(root: Path = REPO) -> dict[str, Path]:
    out = {}
    for pkg in ROOT_PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = f
    return out


def _resolve(module: str, is_pkg: bool, level: int, name: str | None) -> str:
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)] if level > 1 else base
    return ".".join(base + ([name] if name else []))


def imports(root: Path = REPO) -> dict[str, list[tuple[str, list[str], int]]]:
    """module -> [(imported module, names taken from it, line)], relative imports resolved."""
    mods = modules(root)
    out: dict[str, list] = {}
    for mod, f in mods.items():
        tree = ast.parse(f.read_text(), str(f))
        is_pkg = f.name == "__init__.py"
        found = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found += [(a.name, [], node.lineno) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(mod, is_pkg, node.level, node.module) if node.level else node.module
                names = [a.name for a in node.names]
                # "from . import x" may name a submodule
                subs = [n for n in names if f"{target}.{n}" in mods]
                found += [(f"{target}.{n}", [], node.lineno) for n in subs]
                rest = [n for n in names if n not in subs]
                if rest or not subs:
                    found.append((target, rest, node.lineno))
        out[mod] = found
    return out


def stage(module: str) -> str | None:
    """The ranked stage a datagen module belongs to (None outside datagen)."""
    parts = module.split(".")
    if parts[0] != "datagen":
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def violations(root: Path = REPO) -> list[str]:
    graph = imports(root)
    mods = set(graph)
    bad = []
    edges: dict[str, set[str]] = defaultdict(set)
    for mod, found in graph.items():
        src = stage(mod)
        file = modules(root)[mod].relative_to(root)
        for target, names, line in found:
            top = target.split(".")[0]
            where = f"{file}:{line}"
            if top in BLENDER and not mod.startswith("datagen.render"):
                bad.append(f"{where}: {target} imported outside datagen/render")
            if mod.startswith("refmodel") and top == "datagen" and not (target == "datagen.io" or
                                                                        target.startswith("datagen.io.")):
                bad.append(f"{where}: refmodel imports {target}; it may read the data only through datagen.io")
            if top not in ROOT_PACKAGES:
                continue
            known = target if target in mods else next((m for m in mods if target.startswith(m + ".")), None)
            if known is None:
                known = target.rsplit(".", 1)[0] if target.rsplit(".", 1)[0] in mods else target
            if known in mods and known != mod:
                edges[mod].add(known)
            dst = stage(known)
            same_package = known.split(".")[:2] == mod.split(".")[:2]
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private and not same_package:
                bad.append(f"{where}: private {private} imported from {known}")
            if src is None or dst is None or src == dst or dst == "__init__":
                continue
            if src not in RANKS or dst not in RANKS:
                bad.append(f"{where}: {mod} -> {known}: stage not ranked in scripts/import_graph.py")
            elif RANKS[dst] >= RANKS[src]:
                bad.append(f"{where}: {src} (rank {RANKS[src]}) imports {dst} (rank {RANKS[dst]}): upward or sideways")
    bad += [f"import cycle: {' -> '.join(c)}" for c in _cycles(edges)]
    return bad


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    state, stack, found = {}, [], []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                found.append(stack[stack.index(m):] + [m])
            elif m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(edges):
        if n not in state:
            visit(n)
    return found


def stage_graph(root: Path = REPO) -> dict[str, set[str]]:
    """Stage -> the lower stages it imports (refmodel included as a stage of its own)."""
    out: dict[str, set[str]] = defaultdict(set)
    for mod, found in imports(root).items():
        src = "refmodel" if mod.startswith("refmodel") else stage(mod)
        for target, _, _ in found:
            dst = "refmodel" if target.startswith("refmodel") else stage(target)
            if src and dst and src != dst and dst != "__init__" and src != "__init__":
                out[src].add(dst)
    return out


def reduced(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The graph without edges implied by longer paths (its transitive reduction: a DAG)."""

    def reach(a, skip):
        seen, todo = set(), [m for m in graph.get(a, ()) if m != skip]
        while todo:
            n = todo.pop()
            if n not in seen:
                seen.add(n)
                todo += graph.get(n, ())
        return seen

    return {a: {b for b in bs if b not in reach(a, b)} for a, bs in graph.items()}


def draw(path: Path, root: Path = REPO) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    graph = reduced(stage_graph(root))
    ranks = dict(RANKS, refmodel=RANKS["report"])
    nodes = sorted({n for n in graph} | {m for v in graph.values() for m in v}, key=lambda n: (ranks.get(n, 0), n))
    by_rank = defaultdict(list)
    for n in nodes:
        by_rank[ranks.get(n, 0)].append(n)
    pos = {}
    for r, ns in by_rank.items():
        for k, n in enumerate(ns):
            pos[n] = ((k - (len(ns) - 1) / 2) * 1.6, r)
    fig, ax = plt.subplots(figsize=(11, 9))
    for a, targets in graph.items():
        for b in targets:
            (x0, y0), (x1, y1) = pos[a], pos[b]
            ax.annotate("", (x1, y1 + 0.18), (x0, y0 - 0.18),
                        arrowprops=dict(arrowstyle="->", color="#8899aa", lw=0.8, shrinkA=0, shrinkB=0))
    for n, (x, y) in pos.items():
        colour = "#ffe2b3" if n == "refmodel" else ("#dde8f5" if ranks.get(n, 0) > 2 else "#e8e8e8")
        ax.text(x, y, n, ha="center", va="center", fontsize=10,
                bbox=dict(boxstyle="round,pad=0.35", fc=colour, ec="#556677"))
    ax.set_ylim(-0.8, max(by_rank) + 0.8)
    ax.set_xlim(min(x for x, _ in pos.values()) - 1, max(x for x, _ in pos.values()) + 1)
    ax.axis("off")
    ax.set_title("datagen stages: each imports only stages below it\n"
                 "(arrow: imports; edges implied by a longer path left out)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--png", help="draw the stage graph to this file")
    args = p.parse_args(argv)
    bad = violations()
    for line in bad:
        print(line)
    print(f"{len(modules())} modules: {'import rule holds' if not bad else f'{len(bad)} violations'}")
    if args.png:
        print(f"wrote {draw(Path(args.png))}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
