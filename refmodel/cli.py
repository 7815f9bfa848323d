"""The ``refmodel`` command: train, predict, eval."""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

EXIT_INPUT = 2


def _overrides(args) -> list[str]:
    return list(getattr(args, "overrides", []) or [])


def cmd_train(args) -> int:
    from .config import load_config
    from .train import TrainingStopped, train

    cfg = load_config(args.config, _overrides(args))
    try:
        res = train(cfg, args.data, args.out, resume=args.resume, progress=not args.no_progress)
    except TrainingStopped as e:
        print(f"{e}: checkpoint {e.checkpoint} written; resume with: refmodel train --config {args.config} "
              f"--data {args.data} --out {args.out} --resume", file=sys.stderr)
        return e.exit_code
    print(f"trained {res['steps']} steps; loss {res['last'].get('total', float('nan')):.4f}; "
          f"checkpoint {res['checkpoint']}; log {Path(args.out) / 'log.jsonl'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="refmodel", description="The paper's reference model on datagen datasets.")
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train on a dataset", epilog="Overrides key.sub=value may stand anywhere.")
    t.add_argument("--config", required=True, help="configs/model/<name>.yaml")
    t.add_argument("--data", required=True, help="a dataset folder (datagen generate --out)")
    t.add_argument("--out", required=True, help="run folder: checkpoint.pt, log.jsonl, config.yaml")
    t.add_argument("--resume", action="store_true", help="continue from the run folder's checkpoint")
    t.add_argument("--no-progress", action="store_true")
    t.set_defaults(fn=cmd_train)
    add_inference_commands(sub)
    return p


def add_inference_commands(sub) -> None:
    """predict and eval (inference.py, metrics.py), registered here so the parser stays one."""
    from . import evaluate

    evaluate.add_commands(sub)


def main(argv=None) -> int:
    warnings.filterwarnings("ignore", message=".*libvulkan.*")
    from .config import ConfigError
    from .data import DataError
    from .evaluate import PredictionError

    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    args.overrides = [x for x in extra if "=" in x and not x.startswith("-")]
    rest = [x for x in extra if x not in args.overrides]
    if rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    try:
        return args.fn(args)
    except (ConfigError, DataError, PredictionError, FileNotFoundError) as e:
        print(f"error: {e}" if not str(e).startswith("config error") else str(e), file=sys.stderr)
        return EXIT_INPUT


if __name__ == "__main__":
    sys.exit(main())
