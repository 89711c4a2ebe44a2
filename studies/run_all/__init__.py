"""``plantsim run-all``: every study of one preset, independent ones side by side, then the report.

    plantsim run-all [--preset quick|default|paper] [--out DIR] [--sets-preset P] [--force]
                     [--jobs N]

``--out DIR`` is the results root every stage reads and writes below (default ``results``; the
alias ``--results`` names the same option).

The stages, their commands and the stages each one reads the outputs of are the table of
:mod:`studies.stages`, derived from the study registry: the sets, then each study's stages
(:meth:`studies.study.Study.stages`; for the paper's: the offline studies, online-stability, the
RCIS agent, online-robust, timing, objectives), then the report; ``timing`` runs alone (its
:attr:`~studies.study.Study.exclusive`, see below).

**Side by side** (``--jobs N``; default: the cores this process may run on,
``len(os.sched_getaffinity(0))``). A stage starts as soon as every stage it needs has finished
(or was skipped), up to ``N`` at a time, each as its own ``plantsim`` process; among the stages
that are ready the table's order decides. ``timing`` runs alone — no stage beside it, none started
while it runs — because it measures the wall time of each check and a training next to it would
inflate them. The stages that train through a sweep (a study with
:attr:`~studies.study.Study.sweep`: offline-training, sampling-efficiency, the robust agent,
objectives) get ``--workers K`` with ``K`` = the cores divided by the number of
stages running at once when the stage starts (at least 1), so ``N`` stages times their sweep
workers do not oversubscribe the machine; the other stages are one process each. ``--jobs 1``
runs the stages one after another in the table's order in this process.

**Output.** With ``--jobs 1`` a stage's own output (progress bars, tables) comes to the terminal
and one line with its wall time follows it. With more jobs, two stages' progress bars would
overwrite each other, so each stage's whole output (stdout and stderr) goes to its log
``<out>/run-all/<preset>/<stage>.log`` (rewritten when the stage starts; follow one with
``tail -f``), and the terminal shows one line when a stage starts (naming its log), one when it
finishes (with its wall time), the last lines of the log of a stage that failed, and every ten
minutes which stages are still running. The last line names the report.

**Resume.** Resuming is the studies' own: each reuses finished runs, chunks and sets. On top of
that a stage whose ``results.json`` already records exactly the configuration the command would
run is not started at all (``skipped``; the sweep's process count ``workers`` is left out of that
comparison: it changes no result), so a rerun after an interruption goes straight to the
unfinished stages. ``--force`` starts every stage anyway (the studies then still reuse what they
can).

**Failure.** As with ``make -j``: once a stage fails no other stage starts; the stages already
running finish (their results are complete and kept, so the rerun skips them), then run-all ends
with exit status 1 and a line naming the failed stage. Ctrl-C reaches every stage process (they
share the terminal) and each stops as its study does on Ctrl-C; run-all waits a few seconds for
them, stops any still running (SIGINT, then SIGTERM, then SIGKILL) and ends with status 130. A
stage process ends itself when run-all dies (it watches its parent), and a study's sweep workers
end with their stage: no process outlives the run.

The package, one concern per module: :mod:`~studies.run_all.scheduler` (the stages and when each
starts), :mod:`~studies.run_all.runners` (the stage processes) and
:mod:`~studies.run_all.command` (the stages of the stage table, the command line).
"""

from __future__ import annotations

from studies.run_all.command import add_cli, build_stages, rerun_command, results_match
from studies.run_all.runners import StageFailed, SubprocessRunner
from studies.run_all.scheduler import (
    InProcessRunner,
    Stage,
    StageOutcome,
    StageRunner,
    check_jobs,
    run_all,
    stage_argv,
    usable_cores,
)

__all__ = [
    "InProcessRunner",
    "Stage",
    "StageFailed",
    "StageOutcome",
    "StageRunner",
    "SubprocessRunner",
    "add_cli",
    "build_stages",
    "check_jobs",
    "rerun_command",
    "results_match",
    "run_all",
    "stage_argv",
    "usable_cores",
]
