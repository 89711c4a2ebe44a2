"""A parallel, resumable sweep of independent runs (training runs of a study).

A sweep is a list of :class:`Task`: a unique ``key``, the function that performs it and JSON-ready
``args``. The function is named by a *stable* name it was registered under with
:func:`sweep_task` (or, for unregistered functions, ``"package.module:function"``), so moving a
registered function to another module changes nothing a sweep has stored (the function is only
ever the one a :class:`Task` built by code names, never one named by a file). Each finished task
leaves one result file ``<out>/runs/<key>.json``, written atomically by the driver, holding the
task's digest next to the result and the SHA-256 of its own content (``content_sha256``, see
:func:`seal`). The digest hashes the function's name and the arguments with every path inside
the sweep folder written relative to it (``$SWEEP/...``), so a results folder that is copied or
moved, and resumed from its new place, is still recognized. :func:`run_sweep`

* skips every task whose result file is complete, unedited and has the same digest — a rerun
  repeats no work;
* redoes a task whose file is truncated, corrupt, incomplete, edited (content or arguments no
  longer match their hashes), of an older format without a content hash, or from other arguments
  (and says so, one line on stderr naming the file); it never reads such a file as a result;
* runs the rest on a :class:`Backend`: :class:`LocalBackend` (default; one process per core,
  torch limited to one thread each), :class:`RayBackend` (a local Ray instance or an existing Ray
  cluster; ``pip install 'plantsim[ray]'``) or :class:`SerialBackend` (this process);
* shows progress over the ``units`` of all runs: a tqdm bar on a terminal, one line per finished
  task (and at most one status line a minute) when stderr is a file or a pipe;
* on Ctrl-C stops the workers at once and ends with one line saying how many tasks finished (their
  files are kept) and which to rerun, exit status 130, no traceback (:class:`SweepInterrupted`).

A killed sweep therefore loses at most the runs in flight — and of those only the work since their
last checkpoint, if they keep their state with :func:`save_task_state` (the batched training tasks
do, at every test checkpoint: as JSON plus one ``.npz``, never a pickle, so a planted file cannot
run code; a malformed one is refused and its task starts over); a killed driver takes its local
worker processes with it (they watch their parent), so no orphaned run keeps a core busy.

Task functions have the signature ``fn(args: dict, progress: Callable[[int], None]) -> dict``

The package's modules: :mod:`~plantsim.sweep.tasks` (the registry, :class:`Task`, :class:`Job`,
digests), :mod:`~plantsim.sweep.state` (task state between checkpoints),
:mod:`~plantsim.sweep.results` (the sealed result record), :mod:`~plantsim.sweep.backends`
(serial, local processes, Ray; the configured choice), :mod:`~plantsim.sweep.run` (the driver
and its progress).
"""

from plantsim.errors import TaskStateError
from plantsim.io import check_sealed, content_sha256, seal
from plantsim.sweep.backends import (
    BACKENDS,
    Backend,
    LocalBackend,
    RayBackend,
    SerialBackend,
    configure_backend,
    die_with_parent,
    make_backend,
)
from plantsim.sweep.results import execute, read_result
from plantsim.sweep.run import SweepInterrupted, SweepSummary, run_sweep
from plantsim.sweep.state import load_task_state, save_task_state
from plantsim.sweep.tasks import Job, Task, TaskFn, relative_args, sweep_task

__all__ = [
    "BACKENDS",
    "Backend",
    "Job",
    "LocalBackend",
    "RayBackend",
    "SerialBackend",
    "SweepInterrupted",
    "SweepSummary",
    "Task",
    "TaskFn",
    "TaskStateError",
    "check_sealed",
    "configure_backend",
    "content_sha256",
    "die_with_parent",
    "execute",
    "load_task_state",
    "make_backend",
    "read_result",
    "relative_args",
    "run_sweep",
    "save_task_state",
    "seal",
    "sweep_task",
]
