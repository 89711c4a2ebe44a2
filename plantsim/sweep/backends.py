"""Where a sweep's jobs run: this process, local worker processes, or Ray; the configured choice.

Every backend runs :func:`~plantsim.sweep.results.execute` on each job and yields its record;
the driver writes the files. A worker finds a job's function through ``Job.target`` (importing
its module registers the task's name there too), so the registered names work from every
backend. Ray is imported only when the Ray backend runs, torch only in a worker.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol

from plantsim.config import ConfigError
from plantsim.sweep.results import execute
from plantsim.sweep.tasks import Job

BACKENDS = ("local", "ray")
"""Backends :func:`make_backend` can build (``--backend``)."""


class Backend(Protocol):
    """Where jobs run. ``run`` yields ``(job, record)`` as jobs finish (any order); the record is
    :func:`execute`'s, which the driver writes. A failed run raises (after the runs in flight,
    where the backend can wait for them); Ctrl-C stops every run at once."""

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]: ...


class SerialBackend:
    """Runs jobs one after another in this process (debugging, tests, tiny sweeps)."""

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]:
        for job in jobs:
            yield job, execute(job, progress)


# -- local processes ------------------------------------------------------------------------------
_PROGRESS: Any = None  # the worker's progress queue (set by _init_worker)


def _limit_threads() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # a task without torch is fine
        pass


def die_with_parent(parent: int) -> None:
    """End this process within half a second of the process ``parent`` going away (killed,
    crashed): an orphan reparented to init would otherwise finish its work unseen, then sit idle.
    Sweep workers watch their driver; ``run-all``'s stage processes watch ``run-all``."""

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True, name="sweep-parent-watch").start()


def _init_worker(q: Any, parent: int) -> None:
    global _PROGRESS
    _PROGRESS = q
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    die_with_parent(parent)
    _limit_threads()


def _execute_in_worker(job: Job) -> dict[str, Any]:
    q = _PROGRESS
    return execute(job, lambda k: q.put(k))


class LocalBackend:
    """Runs jobs in parallel local processes (``spawn``), torch limited to one thread each.

    Workers ignore Ctrl-C (the driver stops them) and end when the driver process dies.

    Args:
        workers: number of processes; one per core if None.
    """

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ConfigError(f"workers must be >= 1, got {workers}")
        self.workers = workers or os.cpu_count() or 1

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]:
        if not jobs:
            return
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, len(jobs)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(q, os.getpid()),
        )
        pending: dict[Future[dict[str, Any]], Job] = {}
        try:
            pending = {pool.submit(_execute_in_worker, job): job for job in jobs}
            error: BaseException | None = None
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(q, progress)
                for fut in done:
                    job = pending.pop(fut)
                    if fut.cancelled():
                        continue
                    exc = fut.exception()
                    if exc is not None:
                        if error is None:  # runs in flight finish and keep their results;
                            error = exc  # queued ones do not start
                            for other in pending:
                                other.cancel()
                        continue
                    yield job, fut.result()
            _drain(q, progress)
            if error is not None:
                raise error
            pool.shutdown(wait=True)
        except BaseException:
            # Ctrl-C, a closed generator, a failed run: stop every worker now
            for p in list(getattr(pool, "_processes", {}).values()):
                if p.is_alive():
                    p.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            q.close()
            q.join_thread()


def _drain(q: Any, progress: Callable[[int], None]) -> None:
    while True:
        try:
            progress(q.get_nowait())
        except queue.Empty:
            return


# -- Ray ------------------------------------------------------------------------------------------
def _import_ray() -> Any:
    try:
        import ray
    except ImportError as e:
        raise ConfigError(
            "the ray backend needs Ray: pip install 'plantsim[ray]' (or pip install ray)"
        ) from e
    return ray


class _ProgressSink:
    """A Ray actor adding up the units the tasks report (the driver takes them)."""

    def __init__(self) -> None:
        self.n = 0

    def add(self, k: int) -> None:
        self.n += k

    def take(self) -> int:
        n, self.n = self.n, 0
        return n


def _ray_execute(job: Job, sink: Any) -> dict[str, Any]:
    """One job in a Ray worker: one torch thread; progress sent at most twice a second."""
    _limit_threads()
    state = {"pending": 0, "last": time.monotonic()}

    def progress(k: int) -> None:
        state["pending"] += k
        if time.monotonic() - state["last"] >= 0.5:
            sink.add.remote(state["pending"])
            state["pending"], state["last"] = 0, time.monotonic()

    try:
        return execute(job, progress)
    finally:
        if state["pending"]:
            sink.add.remote(state["pending"])


class RayBackend:
    """Runs each job as one Ray task (one CPU each) on a local Ray instance or a Ray cluster.

    The driver writes the result files (atomically, as with the other backends), so results and
    resumption are the same whatever ran them. The tasks read their inputs and save their agents
    under the paths in their arguments: on a cluster, the results folder (and the set files) must
    be on a filesystem every node mounts at the same path, and every node needs this package
    installed (``pip install 'plantsim[ray]'``).

    Args:
        workers: CPUs of the local Ray instance started when ``address`` is None (one per core if
            None); with ``address``, the cluster's own CPUs are used and ``workers`` is ignored.
        address: an existing cluster's address (``ray.init(address=...)``, e.g. ``"auto"`` on a
            cluster node or ``"ray://head:10001"``); None starts a local instance.
        runtime_env: Ray runtime environment of the tasks; by default the driver's current folder
            is put on the workers' ``PYTHONPATH`` (so modules next to it import as in the driver).
    """

    def __init__(
        self,
        workers: int | None = None,
        address: str | None = None,
        runtime_env: dict[str, Any] | None = None,
    ) -> None:
        if workers is not None and workers < 1:
            raise ConfigError(f"workers must be >= 1, got {workers}")
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ConfigError(f"ray address must be a non-empty string, got {address!r}")
        self.workers = workers or os.cpu_count() or 1
        self.address = address
        self.runtime_env = runtime_env

    def _init(self, ray: Any) -> bool:
        """Connect (or start) Ray; True if this call did, so :meth:`run` shuts it down."""
        if ray.is_initialized():
            return False
        env = self.runtime_env
        if env is None:
            path = os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH")) if p)
            env = {"env_vars": {"PYTHONPATH": path, "OMP_NUM_THREADS": "1"}}
        kwargs: dict[str, Any] = {"runtime_env": env, "include_dashboard": False}
        if self.address is None:
            kwargs["num_cpus"] = self.workers
        ray.init(address=self.address, **kwargs)
        return True

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]:
        if not jobs:
            return
        ray = _import_ray()
        started = self._init(ray)
        refs: dict[Any, Job] = {}
        try:
            sink = ray.remote(num_cpus=0)(_ProgressSink).remote()
            remote = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
            refs = {remote.remote(job, sink): job for job in jobs}
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
                k = ray.get(sink.take.remote())
                if k:
                    progress(k)
                for ref in done:
                    job = refs.pop(ref)
                    try:
                        record = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:  # the run's own error, unwrapped
                        raise e.as_instanceof_cause() from None
                    yield job, record
            k = ray.get(sink.take.remote())
            if k:
                progress(k)
        except BaseException:
            for ref in refs:  # a failed run or Ctrl-C: stop the others
                ray.cancel(ref, force=True)
            raise
        finally:
            if started:
                ray.shutdown()


# -- backend selection ----------------------------------------------------------------------------
_DEFAULT: dict[str, Any] = {"backend": "local", "address": None}


def configure_backend(backend: str = "local", ray_address: str | None = None) -> None:
    """Choose what :func:`make_backend` builds for this process (the ``--backend`` and
    ``--ray-address`` options of the study commands).

    Raises:
        ConfigError: an unknown backend, or an address without ``backend="ray"``.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend {backend!r} is not valid; choose one of: {', '.join(BACKENDS)}")
    if ray_address is not None and backend != "ray":
        raise ConfigError(f"a ray address ({ray_address!r}) needs backend 'ray', not {backend!r}")
    _DEFAULT.update(backend=backend, address=ray_address)


def make_backend(workers: int = 0) -> Backend:
    """The configured backend (see :func:`configure_backend`; local by default) with ``workers``
    processes / local Ray CPUs (0 = one per core)."""
    if _DEFAULT["backend"] == "ray":
        return RayBackend(workers or None, address=_DEFAULT["address"])
    return LocalBackend(workers or None)
