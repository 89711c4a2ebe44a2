"""The ``plantsim`` command line.

    plantsim demo [--out DIR] [--steps N]
    plantsim sets compute [--robust] [--preset quick|default|paper] [--out DIR]
    plantsim study offline-training [--preset quick|default|paper] [...]
    plantsim study sampling-efficiency [--preset quick|default|paper] [...]
    plantsim study online-stability [--preset quick|default|paper] [--agent PATH] [...]
    plantsim study online-robust [--preset quick|default|paper] [--agent PATH] [...]
    plantsim study timing [--preset quick|default|paper]
    plantsim study objectives [--preset quick|default|paper] [--no-mpc]
    plantsim --help

Each study module registers its own sub-command; unknown arguments are an error naming them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from plantsim import __version__

__all__ = ["build_parser", "main"]


def _demo(args: argparse.Namespace) -> int:
    from plantsim.config import replace_checked
    from studies.demo import DemoConfig, main

    cfg = DemoConfig()
    changes = {"out_dir": args.out} if args.out else {}
    if args.steps is not None:
        changes["steps"] = args.steps
    main(replace_checked(cfg, **changes))
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every sub-command."""
    parser = argparse.ArgumentParser(
        prog="plantsim",
        description="Safe RL for process control: CSTR FMU, invariant sets, CIS-enhanced PPO.",
    )
    parser.add_argument("--version", action="version", version=f"plantsim {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    demo = sub.add_parser("demo", help="saturated LQR on the CSTR FMU from a few initial states")
    demo.add_argument("--out", help="results folder (default results/demo)")
    demo.add_argument("--steps", type=_positive_int, help="sampling periods per run (default 50)")
    demo.set_defaults(func=_demo)

    from studies import (
        objectives,
        offline_training,
        online_robust,
        online_stability,
        sampling_efficiency,
        sets_study,
        timing,
    )

    sets_study.add_cli(sub)
    study = sub.add_parser("study", help="the paper's studies (tables, figures, results.json)")
    studies = study.add_subparsers(dest="study", metavar="STUDY", required=True)
    offline_training.add_cli(studies)
    sampling_efficiency.add_cli(studies)
    online_stability.add_cli(studies)
    online_robust.add_cli(studies)
    timing.add_cli(studies)
    objectives.add_cli(studies)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``plantsim`` console command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, FileNotFoundError, RuntimeError) as e:
        print(f"plantsim {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
