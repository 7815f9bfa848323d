"""Generate scenes of every real PartNet-Mobility fixture (both folders) and validate them deep.

    .venv/bin/python scripts/check_fixtures.py [--out DIR] [--frames N] [--size WxH] [key.sub=value ...]

Runs configs/paper.yaml (anisotropic resize, flips, random articulation, 1-4 instances)
on a folder that links the models of ../shared/fixtures/partnet_mobility and
../shared/fixtures/partnet_mobility_more, with ``scene.cover=models`` so that every model
leads one scene, then ``validate --deep``. Prints the validator's summary and the worst
part-id agreement per model; exits 1 when any check fails.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIXTURE_DIRS = [REPO.parent / "shared" / "fixtures" / d for d in ("partnet_mobility", "partnet_mobility_more")]


def link_fixtures(dst: Path, limit: int | None = None) -> list[str]:
    """The fixtures of both folders (the first ``limit`` of them, by folder and id) linked into
    ``dst``; the ids linked now."""
    dst.mkdir(parents=True, exist_ok=True)
    for folder in FIXTURE_DIRS:
        if not folder.is_dir():
            raise SystemExit(f"fixtures not found at {folder} (../shared is absent)")
    models = [d for folder in FIXTURE_DIRS for d in sorted(folder.iterdir()) if (d / "mobility.urdf").exists()]
    ids = []
    for d in models[:limit]:
        if not (dst / d.name).exists():
            (dst / d.name).symlink_to(d.resolve())
            ids.append(d.name)
    return ids


def run(out: Path, frames: int, size: tuple[int, int], overrides: list[str], progress: bool = True) -> int:
    from datagen.assets.library import asset_roots, resolve_manifest
    from datagen.config import load_config
    from datagen.pipeline import RunOptions, generate
    from datagen.validate.checks import validate

    link_fixtures(out / "models")
    over = [f"assets.partnet_dir={out / 'models'}", "scene.cover=models", f"camera.per_scene={frames}",
            f"camera.width={size[0]}", f"camera.height={size[1]}", "render.samples=4", "lighting.pool={trainval: 4, test: 2}",
            "lighting.resolution=[32, 64]", "shape.occupancy_points=2000", "shape.faces_per_instance=3000",
            "materials.room_pool={trainval: 16, test: 8}"]
    cfg = load_config(REPO / "configs" / "paper.yaml", over + overrides)
    man = resolve_manifest(cfg, progress=False)
    for split in ("trainval", "test"):
        cfg.splits[split].scenes = sum(m.split == split for m in man.models)
    t = time.perf_counter()
    run = generate(cfg, out / "dataset", RunOptions(progress=progress)).run
    print(f"generated {run.frames} frames in {run.wall_seconds:.0f} s (Cycles {run.seconds['render']:.0f} s, "
          f"shapes {run.seconds['shapes']:.0f} s)")
    rep = validate(out / "dataset", deep=True, progress=progress, roots=asset_roots(cfg, man))
    print(f"validated in {time.perf_counter() - t - run.wall_seconds:.0f} s")
    print(rep.summary())
    worst = defaultdict(lambda: 1.0)
    for c in rep.deep:
        meta = json.loads((out / "dataset" / c.frame / "frame.json").read_text())
        for inst in meta["instances"]:
            worst[inst["model"]] = min(worst[inst["model"]], c.part_agreement)
    missing = sorted({m.id for m in man.models} - set(worst))
    print(f"{len(man.models)} models; part-id agreement, worst frame each model appears in:")
    for m, a in sorted(worst.items()):
        print(f"  {m:10s} {a * 100:6.2f}%")
    if missing:
        print(f"models in no frame: {missing}")
    return 0 if rep.ok and not missing else 1


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", help="work folder (default: a new temporary folder)")
    p.add_argument("--frames", type=int, default=3, help="frames per scene")
    p.add_argument("--size", default="320x180", help="image size WxH")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("overrides", nargs="*", metavar="key.sub=value")
    a = p.parse_args(argv)
    from datagen.config import ConfigError
    from datagen.stopping import Stopped

    try:
        w, h = (int(x) for x in a.size.lower().split("x"))
    except ValueError:
        p.error(f"--size {a.size!r}: expected WxH, e.g. 320x180")
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="datagen-fixtures-"))
    print(f"work folder {out}")
    try:
        return run(out, a.frames, (w, h), a.overrides, progress=not a.no_progress)
    except ConfigError as e:  # --frames, --size or an override out of range: the config's one line
        raise SystemExit(str(e)) from None
    except (Stopped, KeyboardInterrupt) as e:  # a stop signal in generate (which takes them) or elsewhere (Ctrl-C)
        stop = e if isinstance(e, Stopped) else Stopped(signal.SIGINT)
        print(f"check_fixtures: stopped by {stop.name}; run it again to check (its frames so far are in {out})",
              file=sys.stderr)
        return stop.exit_code


if __name__ == "__main__":
    sys.exit(main())
