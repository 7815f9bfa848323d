"""The ``datagen`` command line."""
from __future__ import annotations

import argparse
import errno
import logging
import signal
import sys
import time
import warnings
from pathlib import Path

from .args import UsageError, at_least, file_out, fraction

EXIT_CONFIG = 2
EXIT_DISK = 3


def _quiet() -> None:
    import os

    warnings.filterwarnings("ignore", message=".*libvulkan.*")
    os.environ.setdefault("PYTHONWARNINGS", "ignore:Failed to find system libvulkan")  # spawned workers import SAPIEN
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")


# the repository's, wherever the command runs (make setup installs the package editable from it):
# a path relative to the working directory failed everywhere but the repository's root
DEFAULT_CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "default.yaml")


def _config(args, extra_overrides=(), recorded: dict | None = None):
    """The config of a command: its --config file (or ``recorded``, a dataset's own, where no file
    is given), then the overrides, --seed, --cache-dir and --scenes."""
    from ..config import load_config

    overrides = list(extra_overrides) + list(getattr(args, "overrides", []) or [])
    if getattr(args, "seed", None) is not None:
        overrides.append(f"seed={args.seed}")
    if getattr(args, "cache_dir", None):
        overrides.append(f"cache_dir={args.cache_dir}")
    if args.config is None and recorded is not None:
        cfg = load_config(None, overrides, data=recorded)
    else:
        cfg = load_config(args.config or DEFAULT_CONFIG, overrides)
    if getattr(args, "scenes", None) is not None:
        for split in cfg.splits:
            cfg.splits[split].scenes = args.scenes
    return cfg


def _shard(text: str | None):
    if not text:
        return None
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise UsageError(f"--shard {text!r}: expected i/N, e.g. 0/8") from None
    if not 0 <= i < n:
        raise UsageError(f"--shard {text!r}: need 0 <= i < N")
    return i, n


def cmd_generate(args) -> int:
    from ..fileio import OutputLocked
    from ..pipeline import OutputExists, RunOptions, generate
    from ..record import ConfigMismatch, recorded_config, recorded_shard
    from ..stopping import Stopped

    cfg = _config(args, recorded=recorded_config(Path(args.out)) if args.resume else None)
    shard = _shard(args.shard) or (recorded_shard(Path(args.out)) if args.resume else None)
    splits = args.split or None
    if splits:
        bad = [s for s in splits if s not in cfg.splits]
        if bad:
            print(f"config error: --split {bad[0]!r} is not in the config's splits {sorted(cfg.splits)}", file=sys.stderr)
            return EXIT_CONFIG
    try:
        opts = RunOptions(splits=tuple(splits) if splits else None, resume=args.resume, progress=not args.no_progress,
                          check=args.check, executor=args.executor, address=args.address, shard=shard,
                          verbose=args.verbose, workers=args.workers)
        result = generate(cfg, args.out, opts)
    except (OutputExists, OutputLocked, ConfigMismatch) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except Stopped as e:
        from ..record import count_dataset

        kept = sum(v["scenes"] for v in count_dataset(Path(args.out)).values())
        print(f"stopped by {e.name}: {kept} finished scenes kept in {args.out}, nothing partial; resume with: "
              f"datagen generate --out {args.out} --resume", file=sys.stderr)
        return e.exit_code
    except OSError as e:
        if e.errno != errno.ENOSPC:  # DiskFull from a worker, or the driver's own write
            raise
        print(f"error: no space left on the device ({e.filename or e.strerror}); the finished scenes are kept, "
              "free some space and run again with --resume", file=sys.stderr)
        return EXIT_DISK
    return report_run(result, args.out)


def report_run(result, out) -> int:
    """What a generate run prints: the dataset (from its dataset.json), the run, the checks."""
    data, run, c = result.dataset, result.run, result.check
    print(f"wrote {out}: " + ", ".join(f"{s} {v['scenes']} scenes / {v['frames']} frames"
                                       for s, v in data["splits"].items()))
    if run.frames:
        print(f"this run ({run.executor}, {run.workers} workers): {run.frames} frames of {run.scenes} scenes in "
              f"{run.wall_seconds:.1f} s ({run.frames_per_second:.3f} frames/s; Cycles "
              f"{run.seconds['render'] / run.frames:.2f} s/frame; seconds by stage: "
              + ", ".join(f"{k} {v:.1f}" for k, v in run.seconds.items() if v) + ")")
    if data["camera_rejections"]:
        print("cameras rejected by reason: " + ", ".join(f"{k} {v}" for k, v in data["camera_rejections"].items()))
    for m in data["assets"]["skipped_models"]:
        print(f"skipped model {m.get('model') or m.get('path')}: {m['reason'].splitlines()[0]}", file=sys.stderr)
    if run.resumed_scenes:
        print(f"resumed: {run.resumed_scenes} finished scenes kept")
    for f in data["skipped_scenes"]:
        print(f"skipped scene {f['split']}/{f['scene']}: {f['error'].splitlines()[0]}", file=sys.stderr)
    for e in data["shapes"]["errors"]:
        print(f"shape problem: {e}", file=sys.stderr)
    if c is not None:
        print(f"check: {c.frames - c.failed_frames} of {c.frames} frames of {c.scenes} scenes pass validate --deep")
        for e in c.errors[:20]:
            print(f"  {e}", file=sys.stderr)
        if c.failed_frames:
            return 1
    return 0


def cmd_merge(args) -> int:
    from ..fileio import OutputLocked
    from ..merge import merge

    try:
        data = merge(args.out, args.shards, partial=args.partial)
    except (OutputLocked, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    print(f"merged {len(args.shards)} shards into {args.out}: " + ", ".join(
        f"{s} {v['scenes']} scenes / {v['frames']} frames" for s, v in data["splits"].items()))
    part = data.get("partial_merge")
    if part:
        n = part["shards"]
        print(f"partial: shards missing {[f'{i}/{n}' for i in part['missing']]}, unfinished "
              f"{[f'{i}/{n}' for i in part['unfinished']]} (recorded in dataset.json as partial_merge)")
    return 0


def cmd_validate(args) -> int:
    from ..validate.checks import validate

    if not Path(args.dir).is_dir():  # a mistyped folder: not a dataset with problems to list
        raise UsageError(f"{args.dir}: no such folder")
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
    from ..assets.fit import fit_markdown, paper_fit
    from ..assets.library import require_models
    from ..assets.manifest import Manifest, index_hdris, index_models, index_textures

    file_out(args.out, "my-index.json")
    cfg = _config(args)
    for option, folder in (("--textures", args.textures), ("--hdris", args.hdris)):
        if folder and not Path(folder).is_dir():  # before the models' minutes of indexing
            raise UsageError(f"{option} {folder}: not a folder")
    reference = Manifest.read(args.manifest) if args.manifest else None
    man = require_models(index_models(args.partnet_dir, "partnet", cfg.assets.freeze, args.test_fraction,
                                      progress=True, rules=cfg.assets.rules, reference=reference))
    if args.textures:
        man.textures = index_textures(args.textures, args.test_fraction)
    if args.hdris:
        man.hdris = index_hdris(args.hdris, args.test_fraction)
    fit = paper_fit(man)
    man.write(args.out, relative_root=args.relative)
    table = fit_markdown(fit)
    Path(args.out).with_suffix(".fit.md").write_text(table)
    print(f"indexed {len(man.models)} models into {args.out}; skipped {len(man.skipped)}; "
          f"front turned on {sum(1 for m in man.models if m.yaw_deg)}; to review {len(man.review)}")
    print(table)
    for s in man.skipped:
        print(f"  skipped {s['path']}: {s['reason']}")
    for r in man.review:
        print(f"  review {r['model']}: front {r['status']} (votes {r.get('votes')})")
    if reference is not None:
        print(f"  against {args.manifest}: {len(man.missing)} ids missing here, {len(man.unknown)} ids unknown to it"
              + (f" ({', '.join(man.unknown)})" if man.unknown else ""))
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
    from ..stopping import Stopped, stop_on_signals

    try:
        with stop_on_signals():
            res = fill_cache(cfg, man, todo, progress=True, workers=args.workers or cfg.workers)
    except Stopped as e:
        print(f"stopped by {e.name}: the shapes built so far are kept in {cfg.resolved_cache_dir() / 'shapes'}; "
              "run the command again to build the rest", file=sys.stderr)
        return e.exit_code
    errors = {k: v[1] for k, v in res.items() if v[1]}
    print(f"shapes for {len(res)} assets in {time.perf_counter() - t:.1f} s; cache {cfg.resolved_cache_dir() / 'shapes'}")
    for (m, f), e in errors.items():
        print(f"  {m}{' (flipped)' if f else ''}: {e}")
    return 1 if errors and not args.keep_going else 0


def cmd_assets_preview(args) -> int:
    from ..report.preview import contact_sheet

    file_out(args.out, "fronts.png", (".png", ".jpg", ".jpeg"))
    extra = ["assets.source=manifest", f"assets.manifest={args.manifest}"] if args.manifest else []
    cfg = _config(args, extra)
    per = None if args.all or args.manifest else 1
    path = contact_sheet(cfg, args.out, size=args.size, samples=args.samples, per_category=per)
    print(f"wrote {path}")
    return 0


def cmd_debug_scene(args) -> int:
    from ..report.debug import debug_existing, debug_fresh
    from ..scene.spec import SceneFileError

    scene_dir = args.scene_dir or args.scene
    if scene_dir:
        try:
            paths = debug_existing(Path(scene_dir), Path(args.out))
        except SceneFileError as e:
            raise UsageError(str(e)) from None
    else:
        cfg = _config(args)
        paths = debug_fresh(cfg, args.split, args.index, Path(args.out))
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_stats(args) -> int:
    from ..layout import SPLITS, is_dataset
    from ..report.stats import write_report

    d = Path(args.dir)
    if not is_dataset(d) and not any((d / s).is_dir() for s in SPLITS):
        raise UsageError(f"{d}: not a dataset folder (no dataset.json, no trainval/ or test/)")
    paths, skipped = write_report(d, Path(args.out))
    for w in skipped:
        print(f"skipped {w}", file=sys.stderr)
    for p in paths:
        print(f"wrote {p}")
    if skipped:
        print(f"{len(skipped)} scenes or frames could not be read and are left out of the report "
              "(stats.json: skipped)", file=sys.stderr)
    return 0


def cmd_view(args) -> int:
    from ..report.view import ViewError, write_recording

    try:
        n = write_recording(args.dir, args.out, args.split, args.scene, args.frames, progress=not args.no_progress)
    except ViewError as e:
        raise UsageError(str(e)) from None
    print(f"wrote {args.out}: {n} frames (rerun {args.out} opens it)")
    if args.open:
        import subprocess

        subprocess.Popen([sys.executable, "-m", "rerun", str(args.out)])
    return 0


def cmd_export(args) -> int:
    from ..io import FrameError, is_dataset

    d = Path(args.data)
    if not is_dataset(d):
        raise UsageError(f"{d}: not a dataset folder (dataset.json is missing)")
    out = Path(args.out)
    # into a dataset, Ditto's and PARIS's split folders would be the dataset's own, among its scenes
    if out.resolve() == d.resolve() or is_dataset(out):
        raise UsageError(f"--out {out}: a dataset's folder; an export goes in a folder of its own")
    from ..formats import ExportFolderError, export_folder

    try:
        with export_folder(out, d, args.format):
            written = _export(args, d)
    except FrameError as e:
        raise UsageError(f"{e}; the export stopped there (datagen validate {d} lists every frame that cannot be read)") from None
    except ExportFolderError as e:
        raise UsageError(str(e)) from None
    for p in written:
        print(f"wrote {p}")
    return 0


def _export(args, d: Path) -> list[Path]:
    if args.format == "coco":
        from ..formats.coco import export_coco

        levels = ("instance", "part") if args.level == "both" else (args.level,)
        return export_coco(d, args.out, args.split or ("train", "val", "test"), levels, args.ignored)
    if args.format in ("ditto", "paris"):
        from ..formats.ditto import export_ditto
        from ..formats.paris import export_paris

        try:
            rep = (export_ditto if args.format == "ditto" else export_paris)(d, args.out)
        except ValueError as e:
            raise UsageError(str(e)) from None
        skipped = ", ".join(f"{n} {why}" for why, n in sorted(rep.skipped.items()))
        print(f"{len(rep.written)} files" + (f"; skipped: {skipped}" if skipped else ""))
        return rep.written
    from ..formats.opd import export_opd

    return export_opd(d, args.out)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="datagen", description="Synthetic RGBD datasets of articulated objects.")
    sub = p.add_subparsers(dest="command", required=True)

    def cfg_args(sp, default=DEFAULT_CONFIG):
        sp.add_argument("--config", default=default, help="YAML config (default: the repository's configs/default.yaml"
                        + ("; with --resume, the one the dataset was made with)" if default is None else ")"))
        sp.add_argument("--seed", type=int, help="global seed (overrides the config)")
        sp.add_argument("--cache-dir", help="the asset and shape cache (overrides cache_dir; on a cluster, a folder "
                                            "every node sees)")
        sp.epilog = "Config overrides key.sub=value may stand anywhere among the options."
        sp.set_defaults(takes_overrides=True)

    g = sub.add_parser("generate", help="generate a dataset")
    cfg_args(g, default=None)
    g.add_argument("--out", required=True, help="output folder")
    g.add_argument("--scenes", type=at_least(0), help="scenes per split (overrides the config)")
    g.add_argument("--split", action="append", choices=["trainval", "test"], help="only this split (repeatable)")
    g.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    g.add_argument("--check", action="store_true",
                   help="run validate --deep on every scene as it is written (check.json); exit 1 if a frame fails")
    g.add_argument("--executor", default="local", choices=["local", "ray"], help="where scenes run (default: %(default)s)")
    g.add_argument("--address", help="ray: a cluster to join (auto, or HOST:PORT); none starts a local one")
    g.add_argument("--workers", type=at_least(1), help="worker processes (overrides the config's workers)")
    g.add_argument("--shard", help="i/N: only the i-th of N disjoint scene sets (then datagen merge)")
    g.add_argument("--verbose", action="store_true", help="Blender's own output on the terminal, not in OUT/logs/")
    g.add_argument("--no-progress", action="store_true")
    g.set_defaults(fn=cmd_generate)

    mg = sub.add_parser("merge", help="merge shard outputs (generate --shard i/N) into one dataset")
    mg.add_argument("out")
    mg.add_argument("shards", nargs="+")
    mg.add_argument("--partial", action="store_true",
                    help="merge the shards given though some are missing or unfinished (recorded in dataset.json)")
    mg.set_defaults(fn=cmd_merge)

    v = sub.add_parser("validate", help="check a dataset against its contract")
    v.add_argument("dir")
    v.add_argument("--deep", action="store_true", help="also re-derive labels by ray casting and compare")
    v.add_argument("--no-progress", action="store_true")
    v.set_defaults(fn=cmd_validate)

    a = sub.add_parser("assets", help="asset library tools")
    asub = a.add_subparsers(dest="assets_command", required=True)
    b = asub.add_parser("build-procedural", help="write procedural models of all ten categories")
    b.add_argument("--count", type=at_least(1), default=10, help="models per category")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--out", required=True)
    b.set_defaults(fn=cmd_assets_build)
    i = asub.add_parser("index", help="index a local PartNet-Mobility copy into a manifest (and its paper-fit table)")
    cfg_args(i)
    i.add_argument("--partnet-dir", required=True)
    i.add_argument("--manifest", help="reference ids with their split (assets_manifest/partnet_mobility.json): "
                                      "kept, and the copy checked against them")
    i.add_argument("--out", required=True)
    i.add_argument("--test-fraction", type=fraction, default=0.2)
    i.add_argument("--textures", help="also list the texture sets of this folder")
    i.add_argument("--hdris", help="also list the HDR maps of this folder")
    i.add_argument("--relative", action="store_true", help="store the root relative to the manifest file")
    i.set_defaults(fn=cmd_assets_index)
    s = asub.add_parser("build-shapes", help="fill the shape cache for every asset of the configured source")
    cfg_args(s)
    s.add_argument("--workers", type=at_least(1))
    s.add_argument("--limit", type=at_least(1), help="only the first N assets")
    s.add_argument("--keep-going", action="store_true", help="exit 0 even if some assets fail")
    s.set_defaults(fn=cmd_assets_shapes)
    pv = asub.add_parser("preview", help="contact sheet of every category, closed and opened")
    cfg_args(pv)
    pv.add_argument("--out", required=True)
    pv.add_argument("--size", type=at_least(8), default=256, help="tile size in pixels")
    pv.add_argument("--samples", type=at_least(1), default=16)
    pv.add_argument("--manifest", help="every model of this manifest (e.g. datagen assets index --out), fronts marked")
    pv.add_argument("--all", action="store_true", help="every model of the source, not one per category")
    pv.set_defaults(fn=cmd_assets_preview)

    d = sub.add_parser("debug-scene", help="render one scene with its labels drawn on it")
    cfg_args(d)
    d.add_argument("scene", nargs="?", help="an existing scene folder: DATA_DIR/<split>/<scene_id>")
    d.add_argument("--scene-dir", help="the same, as an option")
    d.add_argument("--split", default="trainval", choices=["trainval", "test"])
    d.add_argument("--index", type=at_least(0), default=0, help="scene index for a fresh scene")
    d.add_argument("--out", required=True)
    d.set_defaults(fn=cmd_debug_scene)

    ex = sub.add_parser("export", help="the dataset for other trainers: COCO masks, OPD's layout (docs/EXPORT.md)")
    exsub = ex.add_subparsers(dest="format", required=True)
    co = exsub.add_parser("coco", help="instances_<split>.json / parts_<split>.json (COCO, compressed RLE masks)")
    co.add_argument("data")
    co.add_argument("--out", required=True)
    co.add_argument("--split", action="append", choices=["train", "val", "trainval", "test"],
                    help="repeatable (default: train, val, test)")
    co.add_argument("--level", default="both", choices=["instance", "part", "both"])
    co.add_argument("--ignored", default="crowd", choices=["crowd", "omit"],
                    help="instances the generator ignored: iscrowd 1 (default) or left out")
    co.set_defaults(fn=cmd_export)
    for name, says in (("opd", "OPD's MotionNet layout: annotations, RGB and depth h5 stores, model attributes"),
                       ("ditto", "Ditto's GeoArtDatasetV0 npz files: two joint states of an instance each "
                                 "(a dataset made with states > 1)"),
                       ("paris", "PARIS's start/ and end/ RGBA views with cameras and trans.json, per instance "
                                 "(a dataset made with states > 1)")):
        fmt = exsub.add_parser(name, help=says)
        fmt.add_argument("data")
        fmt.add_argument("--out", required=True)
        fmt.set_defaults(fn=cmd_export)

    st = sub.add_parser("stats", help="dataset stats report (stats.json and HTML)")
    st.add_argument("dir")
    st.add_argument("--out", required=True)
    st.set_defaults(fn=cmd_stats)

    vw = sub.add_parser("view", help="a dataset's frames as a Rerun recording: cameras, images, masks, cloud, "
                                     "part boxes, joint axes, part meshes")
    vw.add_argument("dir")
    vw.add_argument("--out", required=True, help="the .rrd file")
    vw.add_argument("--split", choices=["trainval", "test"])
    vw.add_argument("--scene", type=at_least(0), help="one scene, by its index")
    vw.add_argument("--frames", type=at_least(1), help="the first N frames only")
    vw.add_argument("--open", action="store_true", help="start the Rerun viewer on it")
    vw.add_argument("--no-progress", action="store_true")
    vw.set_defaults(fn=cmd_view)
    return p


def main(argv=None) -> int:
    _quiet()
    from ..assets.model import AssetError
    from ..config import ConfigError
    from ..fileio import FileError

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if isinstance(getattr(args, "scene", None), str) and "=" in args.scene and not Path(args.scene).exists():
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
    except (UsageError, FileError, FileNotFoundError) as e:  # FileError: a damaged JSON file or frame list
        print(f"error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except OSError as e:  # a path the system refuses (a file where a folder must be, no permission)
        why = "a file is where a folder must be" if e.errno in (errno.EEXIST, errno.ENOTDIR) else e.strerror or e
        print(f"error: {e.filename or ''}: {why}", file=sys.stderr)
        return EXIT_CONFIG
    except KeyboardInterrupt:  # a command without stop handling, or generate before it takes its signals
        print("stopped by SIGINT before it finished; run the same command again", file=sys.stderr)
        return 128 + signal.SIGINT


if __name__ == "__main__":
    sys.exit(main())
