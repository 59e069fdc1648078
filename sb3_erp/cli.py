"""The ``sb3-erp`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from sb3_erp.config import DEFAULT_CONFIG, ConfigError, load_config


def _train(args: argparse.Namespace) -> int:
    from sb3_erp.run import train

    overrides = {}
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.episodes is not None:
        overrides["n_episodes"] = args.episodes
    config = load_config(args.config, args.method, overrides)
    out = Path(args.out) if args.out else Path("runs") / args.method / f"seed{config.seed}"
    model = train(config, out, progress_bar=not args.no_progress, verbose=args.verbose)
    print(f"trained {args.method} for {model.num_episodes} episodes ({model.iteration} iterations); results in {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-erp", description="ERP-BPNN multi-task reinforcement learning on SB3")
    commands = parser.add_subparsers(dest="command", required=True)

    train = commands.add_parser("train", help="train one method with one seed")
    train.add_argument("--method", default="erp-bpnn", help="top-level entry of the config (default: erp-bpnn)")
    train.add_argument("--config", default=str(DEFAULT_CONFIG), help="rl-zoo3-style YAML hyperparameters")
    train.add_argument("--seed", type=int, default=None, help="overrides the config's seed")
    train.add_argument("--episodes", type=int, default=None, help="episode budget across tasks (overrides n_episodes)")
    train.add_argument("--out", default=None, help="run folder (default: runs/<method>/seed<seed>)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("-v", "--verbose", type=int, default=0, help="1: print SB3's logs every iteration")
    train.set_defaults(func=_train)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"sb3-erp: config error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
