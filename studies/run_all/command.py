"""The command ``plantsim run-all``: its stages from the stage table (:mod:`studies.stages`),
whether each is finished (its ``results.json`` records the config its command would run), the
command line and the line that resumes a run.
"""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from studies.common import PRESETS
from studies.run_all.runners import SubprocessRunner
from studies.run_all.scheduler import (
    InProcessRunner,
    Stage,
    StageRunner,
    _seconds,
    check_jobs,
    run_all,
    usable_cores,
)
from studies.stages import DEFAULT_RESULTS, report_dir, stage_table
from studies.study import RunStage

__all__ = ["add_cli", "build_stages", "rerun_command", "results_match"]


def _normalized(obj: Any) -> Any:
    return json.loads(json.dumps(obj))


def _comparable(config: Any) -> Any:
    """A config without ``workers`` (how many processes ran the sweep changes no result)."""
    if isinstance(config, dict):
        return {k: v for k, v in config.items() if k != "workers"}
    return config


def results_match(results_file: Path, config: Any) -> str | None:
    """``"results for this config exist"`` if ``results_file`` is a readable ``results.json``
    whose ``config`` equals ``config`` (a study config dataclass; ``workers`` aside), else
    ``None``."""
    from plantsim.config import to_dict
    from plantsim.io import check_sealed, read_json

    try:
        data = check_sealed(results_file, read_json(results_file))
    except (OSError, ValueError):  # missing, unreadable, corrupt or edited: run the stage
        return None
    if isinstance(data, dict) and _comparable(data.get("config")) == _comparable(
        _normalized(to_dict(config))
    ):
        return f"results for this config exist ({results_file})"
    return None


def _config_of(argv: Sequence[str]) -> tuple[Any, Path] | None:
    """The study config the command ``argv`` would run and its ``results.json`` (studies only)."""
    from studies import cli

    args = cli.build_parser().parse_args(list(argv))
    if args.command != "study":
        return None
    from studies.study import get_study

    study = get_study(args.study)
    cfg = study.config_from_args(args)
    return cfg, study.folder(cfg) / "results.json"


def _cli_stage(planned: RunStage) -> Stage:
    """The :class:`Stage` that runs the planned stage's ``plantsim`` command in this process."""
    argv = list(planned.argv)

    def run() -> None:
        from studies import cli

        code = cli.main(argv)
        if code == 130:  # the command caught Ctrl-C and said so
            raise KeyboardInterrupt
        if code != 0:
            raise RuntimeError(f"`plantsim {' '.join(argv)}` exited with status {code}")

    def finished() -> str | None:
        try:
            found = _config_of(argv)
        except (SystemExit, ValueError, FileNotFoundError):  # let the stage itself report it
            return None
        return None if found is None else results_match(found[1], found[0])

    return Stage(
        planned.name,
        tuple(argv),
        run,
        finished,
        needs=planned.needs,
        exclusive=planned.exclusive,
        takes_workers=planned.takes_workers,
    )


def build_stages(
    preset: str, results: str | Path = DEFAULT_RESULTS, *, sets_preset: str = "default"
) -> list[Stage]:
    """The stages of ``plantsim run-all`` for ``preset``, in the order ``--jobs 1`` runs them,
    each with what it needs (the stage table, :func:`studies.stages.stage_table`).

    The sets and the report always run: the sets stage reuses the set files by hash in about a
    second, and the report is cheap and must reflect every stage before it.
    """
    return [_cli_stage(s) for s in stage_table(preset, results, sets_preset=sets_preset)]


# -- command line ---------------------------------------------------------------------------------
def _jobs_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 1:
        raise argparse.ArgumentTypeError(
            f"expected a whole number >= 1 (stages run at once), got {text!r}; the default is "
            f"the {usable_cores()} cores this process may use, 1 runs the stages one after another"
        )
    return value


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM: stop the stages as on Ctrl-C


def rerun_command(args: argparse.Namespace) -> str:
    """The ``plantsim run-all`` command that resumes the run ``args`` describes: the options given
    (``--preset``, and ``--out``, ``--sets-preset``, ``--jobs`` where they differ from their
    defaults), without ``--force``, so that the stages this run finished are skipped."""
    argv = ["plantsim", "run-all", "--preset", args.preset]
    if Path(args.out) != Path(DEFAULT_RESULTS):
        argv += ["--out", str(args.out)]
    if args.sets_preset != "default":
        argv += ["--sets-preset", args.sets_preset]
    if args.jobs is not None:
        argv += ["--jobs", str(args.jobs)]
    return shlex.join(argv)


def _cli(args: argparse.Namespace) -> int:
    jobs = check_jobs(args.jobs if args.jobs is not None else usable_cores())
    stages = build_stages(args.preset, args.out, sets_preset=args.sets_preset)
    rerun = rerun_command(args)
    runner: StageRunner = InProcessRunner()
    if jobs > 1:
        log_dir = Path(args.out) / "run-all" / args.preset
        runner = SubprocessRunner(log_dir)
        print(
            f"run-all: {len(stages)} stages, up to {jobs} at a time on {usable_cores()} cores; "
            f"each stage's output in {log_dir}/<stage>.log"
        )
    previous = signal.signal(signal.SIGTERM, _interrupt)
    t0 = time.perf_counter()
    try:
        run_all(stages, force=args.force, jobs=jobs, runner=runner)
    except KeyboardInterrupt:
        print(f"run-all: interrupted; rerun `{rerun}` to resume", file=sys.stderr)
        return 130
    except Exception as e:
        print(f"run-all: stopped ({e}); fix it and rerun `{rerun}` to resume", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    out = report_dir(args.out, args.preset)
    print(f"run-all: {len(stages)} stages in {_seconds(time.perf_counter() - t0).strip()}")
    print(f"report: {out / 'report.html'} (and report.md)")
    return 0


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``run-all`` on the top-level subparsers."""
    p = subparsers.add_parser(
        "run-all",
        help="every study of a preset in dependency order, then the report (resumable)",
    )
    p.add_argument("--preset", choices=PRESETS, default="quick", help="study size (default quick)")
    p.add_argument(
        "--out",
        "--results",
        dest="out",
        metavar="DIR",
        default=DEFAULT_RESULTS,
        help="results root every stage reads and writes below (default results)",
    )
    p.add_argument(
        "--sets-preset",
        choices=PRESETS,
        default="default",
        help="grid of the invariant sets (default: default, the sets every preset uses)",
    )
    p.add_argument("--force", action="store_true", help="start every stage, even finished ones")
    p.add_argument(
        "--jobs",
        type=_jobs_arg,
        metavar="N",
        help=f"stages run at once, each its own process with its output in a log (default: the "
        f"cores this process may use, here {usable_cores()}; 1: one after another, output here)",
    )
    p.set_defaults(func=_cli)
    return p
