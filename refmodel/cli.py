"""The ``refmodel`` command: train, predict, eval."""
from __future__ import annotations

import argparse
import errno
import signal
import sys
import warnings
from pathlib import Path

EXIT_INPUT = 2


def _overrides(args) -> list[str]:
    return list(getattr(args, "overrides", []) or [])


def cmd_train(args) -> int:
    from .config import load_ref_config
    from .train import TrainingStopped, train, train_segmentation

    cfg = load_ref_config(args.config, _overrides(args))
    fn = train_segmentation if args.command == "train-seg" else train
    try:
        res = fn(cfg, args.data, args.out, resume=args.resume, progress=not args.no_progress)
    except TrainingStopped as e:
        print(f"{e}: checkpoint {e.checkpoint} written; resume with: refmodel {args.command} --config {args.config} "
              f"--data {args.data} --out {args.out} --resume", file=sys.stderr)
        return e.exit_code
    if not res["main"]:  # torchrun: the first process speaks for all
        return 0
    paused = f" of {res['total']} (train.pause_at: --resume goes on)" if res["steps"] < res["total"] else ""
    print(f"trained {res['steps']} steps{paused}; loss {res['last'].get('total', float('nan')):.4f}; "
          f"checkpoint {res['checkpoint']}; log {Path(args.out) / 'log.jsonl'}")
    return 0


def frame_count(text: str) -> int:
    """--frames: a count of at least 1 (a slice's -1 would silently leave out the last frame)."""
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer of at least 1")
    return int(text)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="refmodel", description="The paper's reference model on datagen datasets.")
    sub = p.add_subparsers(dest="command", required=True)
    for name, what in (("train", "train the detector on a dataset"),
                       ("train-seg", "train the foreground segmentation model (the config's segment section)")):
        t = sub.add_parser(name, help=what, epilog="Overrides key.sub=value may stand anywhere. Under torchrun, one "
                                                   "process per GPU (docs/REFMODEL.md).")
        t.add_argument("--config", required=True, help="configs/model/<name>.yaml")
        t.add_argument("--data", required=True, help="a dataset folder (datagen generate --out)")
        t.add_argument("--out", required=True, help="run folder: checkpoint.pt, log.jsonl, config.yaml")
        t.add_argument("--resume", action="store_true", help="continue from the run folder's checkpoint")
        t.add_argument("--no-progress", action="store_true")
        t.set_defaults(fn=cmd_train)
    pr = sub.add_parser("predict", help="predict parts for every frame of a split")
    pr.add_argument("--checkpoint", help="a run's checkpoint.pt (not needed with --oracle)")
    pr.add_argument("--data", required=True)
    pr.add_argument("--split", default="test")
    pr.add_argument("--out", required=True)
    pr.add_argument("--mask", choices=["predicted", "none", "gt"],
                    help="the cloud's foreground (default: the config's data.mask): the segmentation model's, none "
                         "(Ours-BG), or the ground truth's (an upper bound)")
    pr.add_argument("--seg-checkpoint", help="with --mask predicted: a train-seg checkpoint (default: the "
                                             "checkpoint's folder/seg/checkpoint.pt)")
    pr.add_argument("--oracle", action="store_true", help="write the ground truth as predictions (self-check)")
    pr.add_argument("--no-fusion", action="store_true",
                    help="the paper's 'w/o QO, PF, kIoU': one run of the training N_q queries, box NMS")
    pr.add_argument("--vis", action="store_true", help="a picture and a GLB per frame")
    pr.add_argument("--frames", type=frame_count, help="only the first N frames")
    pr.add_argument("--no-progress", action="store_true")
    pr.set_defaults(fn=cmd_predict)
    e = sub.add_parser("eval", help="score predictions as the paper's tables")
    e.add_argument("--data", required=True)
    e.add_argument("--pred", required=True)
    e.add_argument("--split", default="test")
    e.add_argument("--out", required=True)
    e.add_argument("--frames", type=frame_count, help="only the first N frames")
    e.add_argument("--name", default="model", help="row label in the tables")
    e.add_argument("--mask-only", action="store_true",
                   help="score the foreground masks (mask.png) alone, no shape or part: a segmentation model's, "
                        "predicted with --oracle")
    e.set_defaults(fn=cmd_eval)
    v = sub.add_parser("view", help="predictions beside the ground truth as a Rerun recording (.rrd)")
    v.add_argument("pred", help="a predictions folder (refmodel predict --out)")
    v.add_argument("--data", required=True)
    v.add_argument("--split", default="test")
    v.add_argument("--out", required=True, help="the .rrd file")
    v.add_argument("--frames", type=frame_count, help="only the first N frames")
    v.set_defaults(fn=cmd_view)
    return p


def cmd_predict(args) -> int:
    from .predict import PredictOptions, predict

    opts = PredictOptions(split=args.split, checkpoint=args.checkpoint, oracle=args.oracle, vis=args.vis,
                          fusion=False if args.no_fusion else None, frames=args.frames, progress=not args.no_progress,
                          overrides=tuple(args.overrides), mask=args.mask, seg_checkpoint=args.seg_checkpoint)
    res = predict(args.data, args.out, opts)
    print(f"predicted {res['frames']} frames into {args.out} ({res['seconds_per_frame']:.2f} s/frame; "
          f"mask {res['mask']})")
    return 0


def cmd_eval(args) -> int:
    import time

    from .evaluate import evaluate, write_report

    t = time.perf_counter()
    r = evaluate(args.data, args.pred, args.split, frames=args.frames, mask_only=args.mask_only)
    r["seconds_per_frame"] = (time.perf_counter() - t) / max(r["frames"], 1)
    print(write_report(r, Path(args.out), args.name))
    print(f"wrote {Path(args.out) / 'metrics.json'} and {Path(args.out) / 'metrics.md'}")
    return 0


def cmd_view(args) -> int:
    from .view import write_recording

    n = write_recording(args.pred, args.data, args.out, args.split, args.frames)
    print(f"wrote {args.out}: {n} frames, predictions beside the ground truth (rerun {args.out} opens it)")
    return 0


def main(argv=None) -> int:
    warnings.filterwarnings("ignore", message=".*libvulkan.*")
    from datagen.io import FrameError, OutputLocked

    from .config import ConfigError
    from .checkpoint import CheckpointError
    from .frames import DataError
    from .predictions import PredictionError

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    args.overrides = [x for x in extra if "=" in x and not x.startswith("-")]
    rest = [x for x in extra if x not in args.overrides]
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    try:
        return args.fn(args)
    except (ConfigError, DataError, FrameError, PredictionError, CheckpointError, FileNotFoundError, OutputLocked) as e:
        line = one_line(e)
        print(line if line.startswith("config error") else f"error: {line}", file=sys.stderr)
        return EXIT_INPUT
    except OSError as e:  # an --out the system refuses (a file where a folder must be, no permission)
        why = "a file is where a folder must be" if e.errno in (errno.EEXIST, errno.ENOTDIR) else e.strerror or e
        print(f"error: {e.filename or ''}: {why}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:  # Ctrl-C in predict or eval (training takes it itself, at a step's end)
        print("stopped by SIGINT before it finished; run the same command again", file=sys.stderr)
        return 128 + signal.SIGINT


def one_line(e: Exception) -> str:
    """An input error's message. One raised in a DataLoader worker reaches the trainer wrapped by
    torch with the worker's traceback; its last line is the original "module.Error: message"."""
    text = str(e).strip()
    if "\n" not in text:
        return text
    last = text.splitlines()[-1]
    prefix = f"{type(e).__module__}.{type(e).__qualname__}: "
    return last.removeprefix(prefix)


if __name__ == "__main__":
    sys.exit(main())
