"""The ``datagen`` command line."""
from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings
from pathlib import Path

EXIT_CONFIG = 2


class UsageError(ValueError):
    """A command's input is missing or of the wrong kind; printed as one line, exit code 2."""


def _quiet() -> None:
    warnings.filterwarnings("ignore", message=".*libvulkan.*")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")


def _config(args, extra_overrides=()):
    from ..config import load_config

    overrides = list(extra_overrides) + list(getattr(args, "overrides", []) or [])
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    cfg = load_config(args.config, overrides)
    if getattr(args, "scenes", None) is not None:
        for split in cfg.splits:
            cfg.splits[split].scenes = args.scenes
    return cfg


def cmd_generate(args) -> int:
    from ..pipeline import OutputExists, generate

    cfg = _config(args)
    splits = args.split or None
    if splits:
        bad = [s for s in splits if s not in cfg.splits]
        if bad:
            print(f"config error: --split {bad[0]!r} is not in the config's splits {sorted(cfg.splits)}", file=sys.stderr)
            return EXIT_CONFIG
    try:
        summary = generate(cfg, args.out, splits, resume=args.resume, progress=not args.no_progress, check=args.check)
    except OutputExists as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    t = summary["timings"]
    frames = t["frames"]
    wall = summary["wall_seconds"]
    print(f"wrote {args.out}: " + ", ".join(f"{s} {v['scenes']} scenes / {v['frames']} frames"
                                            for s, v in summary["splits"].items()))
    if frames:
        print(f"this run: {frames} frames in {wall:.1f} s ({wall / frames:.2f} s/frame; Cycles {t['render_seconds'] / frames:.2f} s/frame)")
    if summary["resumed_scenes"]:
        print(f"resumed: {summary['resumed_scenes']} finished scenes kept")
    for f in summary["skipped_scenes"]:
        print(f"skipped scene {f['split']}/{f['scene']}: {f['error'].splitlines()[0]}", file=sys.stderr)
    for e in summary.get("shapes", {}).get("errors", []):
        print(f"shape problem: {e}", file=sys.stderr)
    c = summary.get("check")
    if c is not None:
        print(f"check: {c['frames'] - c['failed_frames']} of {c['frames']} frames of {c['scenes']} scenes pass validate --deep")
        for e in c["errors"][:20]:
            print(f"  {e}", file=sys.stderr)
        if c["failed_frames"]:
            return 1
    return 0


def cmd_validate(args) -> int:
    from ..validate.checks import validate

    rep = validate(args.dir, deep=args.deep, progress=not args.no_progress)
    print(rep.summary())
    return 0 if rep.ok else 1


def cmd_assets_build(args) -> int:
    from ..assets.manifest import index_models
    from ..assets.procedural import build_library

    out = Path(args.out)
    build_library(out, args.count, args.seed, progress=True)
    man = index_models(out, "procedural")
    man.write(out / "manifest.json")
    print(f"wrote {len(man.models)} procedural models to {out} ({len(man.skipped)} skipped)")
    return 0


def cmd_assets_index(args) -> int:
    from ..assets.manifest import index_models
    from ..config import FreezeConfig

    from ..assets.manifest import index_hdris, index_textures

    man = index_models(args.partnet_dir, "partnet", FreezeConfig(), args.test_fraction, progress=True)
    if args.textures:
        man.textures = index_textures(args.textures, args.test_fraction)
    if args.hdris:
        man.hdris = index_hdris(args.hdris, args.test_fraction)
    man.write(args.out, relative_root=args.relative)
    by_cat = {}
    for m in man.models:
        by_cat.setdefault(m.category, {"trainval": 0, "test": 0})[m.split] += 1
    print(f"indexed {len(man.models)} models into {args.out}; skipped {len(man.skipped)}")
    for c, v in sorted(by_cat.items()):
        print(f"  {c:16s} trainval {v['trainval']:4d}  test {v['test']:4d}")
    for s in man.skipped:
        print(f"  skipped {s['path']}: {s['reason']}")
    return 0


def cmd_assets_shapes(args) -> int:
    from ..assets.library import resolve_manifest
    from ..shape.cache import fill_cache

    cfg = _config(args)
    man = resolve_manifest(cfg)
    todo = [(m.id, f) for m in man.models for f in (False, True)]
    if args.limit:
        todo = todo[: args.limit]
    t = time.perf_counter()
    res = fill_cache(cfg, man, todo, progress=True, workers=args.workers or cfg.workers)
    errors = {k: v[1] for k, v in res.items() if v[1]}
    print(f"shapes for {len(res)} assets in {time.perf_counter() - t:.1f} s; cache {cfg.resolved_cache_dir() / 'shapes'}")
    for (m, f), e in errors.items():
        print(f"  {m}{' (flipped)' if f else ''}: {e}")
    return 1 if errors and not args.keep_going else 0


def cmd_assets_preview(args) -> int:
    from ..report.preview import contact_sheet

    cfg = _config(args)
    path = contact_sheet(cfg, args.out, size=args.size, samples=args.samples)
    print(f"wrote {path}")
    return 0


def cmd_debug_scene(args) -> int:
    from ..report.debug import debug_existing, debug_fresh

    scene_dir = args.scene_dir or args.scene
    if scene_dir:
        paths = debug_existing(Path(scene_dir), Path(args.out))
    else:
        cfg = _config(args)
        paths = debug_fresh(cfg, args.split, args.index, Path(args.out))
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_stats(args) -> int:
    from ..layout import DATASET_FILE, SPLITS
    from ..report.stats import write_report

    d = Path(args.dir)
    if not (d / DATASET_FILE).is_file() and not any((d / s).is_dir() for s in SPLITS):
        raise UsageError(f"{d}: not a dataset folder (no dataset.json, no trainval/ or test/)")
    paths = write_report(d, Path(args.out))
    for p in paths:
        print(f"wrote {p}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="datagen", description="Synthetic RGBD datasets of articulated objects.")
    sub = p.add_subparsers(dest="command", required=True)

    def cfg_args(sp, default="configs/default.yaml"):
        sp.add_argument("--config", default=default, help="YAML config (default: %(default)s)")
        sp.add_argument("--seed", type=int, help="global seed (overrides the config)")
        sp.epilog = "Config overrides key.sub=value may stand anywhere among the options."
        sp.set_defaults(takes_overrides=True)

    g = sub.add_parser("generate", help="generate a dataset")
    cfg_args(g)
    g.add_argument("--out", required=True, help="output folder")
    g.add_argument("--scenes", type=int, help="scenes per split (overrides the config)")
    g.add_argument("--split", action="append", choices=["trainval", "test"], help="only this split (repeatable)")
    g.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    g.add_argument("--check", action="store_true",
                   help="run validate --deep on every scene as it is written (check.json); exit 1 if a frame fails")
    g.add_argument("--no-progress", action="store_true")
    g.set_defaults(fn=cmd_generate)

    v = sub.add_parser("validate", help="check a dataset against its contract")
    v.add_argument("dir")
    v.add_argument("--deep", action="store_true", help="also re-derive labels by ray casting and compare")
    v.add_argument("--no-progress", action="store_true")
    v.set_defaults(fn=cmd_validate)

    a = sub.add_parser("assets", help="asset library tools")
    asub = a.add_subparsers(dest="assets_command", required=True)
    b = asub.add_parser("build-procedural", help="write procedural models of all ten categories")
    b.add_argument("--count", type=int, default=10, help="models per category")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", required=True)
    b.set_defaults(fn=cmd_assets_build)
    i = asub.add_parser("index", help="index a local PartNet-Mobility copy into a manifest")
    i.add_argument("--partnet-dir", required=True)
    i.add_argument("--out", required=True)
    i.add_argument("--test-fraction", type=float, default=0.2)
    i.add_argument("--textures", help="also list the texture sets of this folder")
    i.add_argument("--hdris", help="also list the HDR maps of this folder")
    i.add_argument("--relative", action="store_true", help="store the root relative to the manifest file")
    i.set_defaults(fn=cmd_assets_index)
    s = asub.add_parser("build-shapes", help="fill the shape cache for every asset of the configured source")
    cfg_args(s)
    s.add_argument("--workers", type=int)
    s.add_argument("--limit", type=int, help="only the first N assets")
    s.add_argument("--keep-going", action="store_true", help="exit 0 even if some assets fail")
    s.set_defaults(fn=cmd_assets_shapes)
    pv = asub.add_parser("preview", help="contact sheet of every category, closed and opened")
    cfg_args(pv)
    pv.add_argument("--out", required=True)
    pv.add_argument("--size", type=int, default=256, help="tile size in pixels")
    pv.add_argument("--samples", type=int, default=16)
    pv.set_defaults(fn=cmd_assets_preview)

    d = sub.add_parser("debug-scene", help="render one scene with its labels drawn on it")
    cfg_args(d)
    d.add_argument("scene", nargs="?", help="an existing scene folder: DATA_DIR/<split>/<scene_id>")
    d.add_argument("--scene-dir", help="the same, as an option")
    d.add_argument("--split", default="trainval", choices=["trainval", "test"])
    d.add_argument("--index", type=int, default=0, help="scene index for a fresh scene")
    d.add_argument("--out", required=True)
    d.set_defaults(fn=cmd_debug_scene)

    st = sub.add_parser("stats", help="dataset stats report (stats.json and HTML)")
    st.add_argument("dir")
    st.add_argument("--out", required=True)
    st.set_defaults(fn=cmd_stats)
    return p


def main(argv=None) -> int:
    _quiet()
    from ..assets.model import AssetError
    from ..config import ConfigError

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if getattr(args, "scene", None) and "=" in args.scene and not Path(args.scene).exists():
        extra.insert(0, args.scene)  # debug-scene's optional positional took an override
        args.scene = None
    args.overrides = [x for x in extra if "=" in x and not x.startswith("-")]
    rest = [x for x in extra if x not in args.overrides]
    if rest or (args.overrides and not getattr(args, "takes_overrides", False)):
        parser.error(f"unrecognized arguments: {' '.join(rest or args.overrides)}")
    try:
        return args.fn(args)
    except ConfigError as e:
        print(str(e), file=sys.stderr)
        return EXIT_CONFIG
    except AssetError as e:
        print(f"asset error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except (UsageError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
