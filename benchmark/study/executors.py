"""Executors of the study runner: where :func:`benchmark.study.jobs.execute_run` runs.

Both take jobs one at a time (``submit``) and hand back finished outcomes (``wait``);
the runner decides what to submit. A job's numbers depend only on its spec (seeds
derive from it, one torch thread per worker), so both executors give the same results.

- ``local``: a process pool on this machine, one process per CPU by default. Workers
  die with the runner (Linux: ``PR_SET_PDEATHSIG``), so killing the runner leaves no
  orphan training a run; a worker that dies mid-run (killed, out of memory) has its
  run resubmitted, up to ``max_attempts`` times in all.
- ``ray``: Ray tasks with one CPU each, on a cluster (``address``) or a local Ray
  instance; a task whose worker or node dies, or whose ship to the driver fails, is
  retried by Ray (``max_retries``). By
  default the workers need nothing shared: each trains in a scratch directory of its node,
  ships the run to the driver at every checkpoint and returns it at the end; the driver
  alone writes the study directory, and a retried task resumes from the last shipped
  checkpoint (:mod:`benchmark.study.remote_run`). ``shared_storage``: the workers train in
  the study directory itself, which every node must then mount (a shared file system).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Iterator
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from benchmark.run.snapshot import RunSnapshot
from benchmark.study.jobs import RunJob, RunOutcome, execute_run
from benchmark.study.remote_run import (
    CheckpointInbox,
    RemoteResult,
    ShipError,
    StudyWriter,
    train_remotely,
)

DEFAULT_MAX_ATTEMPTS = 3
"""Attempts at a run whose worker process dies, before it is marked failed."""


class Executor(Protocol):
    """What the study runner drives."""

    workers: int
    """Runs trained at the same time."""

    def submit(self, job: RunJob) -> None:
        """Start ``job`` (at most ``workers`` are submitted and unfinished at once)."""

    def wait(self, timeout_s: float) -> list[RunOutcome]:
        """Outcomes of jobs finished since the last call (waits up to ``timeout_s``)."""

    def close(self) -> None:
        """Stop the workers."""


def usable_cpus() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
        (os.cpu_count() or 1)


def _ignore_signal(signum: int, frame: object) -> None:
    """A Python-level no-op. Not ``SIG_IGN``: a signal already delivered but not yet handled
    when the handler changes (Ctrl-C's SIGINT, then the runner's SIGTERM) would make
    CPython raise ``OSError: Signal 15 ignored due to race condition`` in the clean-up."""


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""Ctrl-C (to the whole foreground process group, workers included) and the runner's stop."""

_running = threading.Event()
"""Set in a worker while it executes a run (a stop then has a run to record)."""


def _stop_worker(signum: int, frame: object) -> None:
    """SIGTERM/SIGINT in a worker: stop like Ctrl-C (the run records 'interrupted' and its
    atomic writes remove their temp files), and let no signal that follows cut the clean-up
    short: already delivered ones go to a no-op, later ones stay blocked (the worker exits
    with them pending). An idle worker has nothing to record and exits at once, quietly
    (raised there, KeyboardInterrupt would print a traceback from the pool's loop)."""
    for stop in STOP_SIGNALS:
        signal.signal(stop, _ignore_signal)
    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    if not _running.is_set():
        os._exit(130)
    raise KeyboardInterrupt


def _init_local_worker() -> None:
    """One BLAS/torch thread per worker; stop cleanly on SIGTERM or SIGINT; die with the
    runner (Linux). Progress bars' locks are thread locks here: tqdm's default is a
    multiprocessing semaphore, which a worker that stops with ``os._exit`` never releases,
    and the resource tracker then warns of 'leaked semaphore objects' when the study ends
    (a worker draws no bar on the terminal anyway; the runner reads status files)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    for stop in STOP_SIGNALS:
        signal.signal(stop, _stop_worker)
    # Spawned with the stop signals blocked (LocalExecutor.submit): one that came while the
    # interpreter started and imported is delivered now, to _stop_worker.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    from tqdm import tqdm

    tqdm.set_lock(threading.RLock())
    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1
        ctypes.CDLL(None).prctl(pr_set_pdeathsig, signal.SIGKILL)
    import torch

    torch.set_num_threads(1)


def _execute_in_worker(job: RunJob) -> RunOutcome:
    """``execute_run`` in a pool worker; a stopped worker exits once its run has recorded
    the interruption (the pool would otherwise keep it waiting for more work)."""
    _running.set()
    try:
        return execute_run(job)
    except KeyboardInterrupt:
        sys.stderr.flush()
        os._exit(130)
    finally:
        _running.clear()


WORKER_STOP_TIMEOUT_S = 30.0
"""How long a stopped worker may take to record its run as interrupted."""


@contextlib.contextmanager
def _stop_signals_held() -> Iterator[None]:
    """Ctrl-C and SIGTERM go to a no-op while the block runs (main thread only; elsewhere
    Python cannot change handlers), then their handlers are restored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {stop: signal.signal(stop, _ignore_signal) for stop in STOP_SIGNALS}
    try:
        yield
    finally:
        for stop, handler in previous.items():
            signal.signal(stop, handler)


class LocalExecutor:
    """A spawn-context process pool; rebuilt (and its runs resubmitted) if a worker dies."""

    def __init__(self, workers: int | None = None,
                 max_attempts: int = DEFAULT_MAX_ATTEMPTS) -> None:
        self.workers = workers or usable_cpus()
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1; got {self.workers}")
        self.max_attempts = max_attempts
        self._pool = self._new_pool()
        self._futures: dict[concurrent.futures.Future, RunJob] = {}
        self._attempts: dict[str, int] = {}

    def _new_pool(self) -> concurrent.futures.ProcessPoolExecutor:
        return concurrent.futures.ProcessPoolExecutor(
            self.workers, mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_local_worker)

    def submit(self, job: RunJob) -> None:
        self._attempts[job.spec.run_id] = self._attempts.get(job.spec.run_id, 0) + 1
        # Submitting may spawn a worker: it inherits this thread's signal mask, so with the
        # stop signals blocked here a Ctrl-C during its start-up (seconds of imports, where
        # Python's default handler would print a KeyboardInterrupt traceback) waits for
        # _init_local_worker's handler. Here they stay pending for the moment only.
        held = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            self._futures[self._pool.submit(_execute_in_worker, job)] = job
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)

    def wait(self, timeout_s: float) -> list[RunOutcome]:
        if not self._futures:
            return []
        done, _ = concurrent.futures.wait(self._futures, timeout=timeout_s,
                                          return_when=concurrent.futures.FIRST_COMPLETED)
        outcomes: list[RunOutcome] = []
        broken: list[RunJob] = []
        for future in done:
            job = self._futures.pop(future)
            try:
                outcomes.append(future.result())
            except BrokenProcessPool:
                broken.append(job)
            except Exception as error:  # a bug outside the run itself: report it, go on
                outcomes.append(RunOutcome(job.spec.run_id, "failed",
                                           f"{type(error).__name__}: {error}"))
        if broken:
            # Every unfinished future of a broken pool fails: rebuild it, resubmit them all.
            broken.extend(self._futures.values())
            self._futures.clear()
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            for job in broken:
                if self._attempts[job.spec.run_id] >= self.max_attempts:
                    outcomes.append(RunOutcome(
                        job.spec.run_id, "failed",
                        f"worker process died {self.max_attempts} times during this run"))
                else:
                    self.submit(job)
        return outcomes

    def close(self) -> None:
        if self._futures:
            # Runs still going (the runner was interrupted): stop their workers now; each
            # run keeps its last checkpoint and resumes on the next invocation. A second
            # Ctrl-C meanwhile must not cut this short (a traceback, runs not recorded).
            with _stop_signals_held():
                processes = list(getattr(self._pool, "_processes", {}).values())
                for process in processes:
                    process.terminate()
                for process in processes:  # let each record 'interrupted' and clean up
                    process.join(timeout=WORKER_STOP_TIMEOUT_S)
                self._futures.clear()
                self._pool.shutdown(wait=True, cancel_futures=True)
            return
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayInbox:
    """Calls to the :class:`~benchmark.study.remote_run.CheckpointInbox` actor, each waited
    for (a ship returns once the driver's node holds the snapshot)."""

    def __init__(self, handle: Any) -> None:
        self.handle = handle

    def _call(self, method: str, *args: Any) -> Any:
        import ray

        return ray.get(getattr(self.handle, method).remote(*args))

    def open(self, run_id: str, snapshot: RunSnapshot | None) -> None:
        self._call("open", run_id, snapshot)

    def begin(self, run_id: str) -> tuple[int, RunSnapshot | None]:
        return self._call("begin", run_id)

    def ship(self, run_id: str, attempt: int, snapshot: RunSnapshot) -> bool:
        return self._call("ship", run_id, attempt, snapshot)

    def take(self) -> list[RunSnapshot]:
        return self._call("take")

    def close(self, run_id: str) -> None:
        self._call("close", run_id)


def _train_on_ray_worker(job: RunJob, inbox: Any) -> RemoteResult:
    """A Ray task: :func:`~benchmark.study.remote_run.train_remotely`, shipping to the
    driver's inbox actor."""
    return train_remotely(job, RayInbox(inbox))


class RayExecutor:
    """Ray tasks of one CPU each; Ray retries a task whose worker process or node dies.

    By default no worker needs the study directory: each trains in a scratch directory of
    its node and ships the run to the driver at every checkpoint and at the end
    (:mod:`benchmark.study.remote_run`); the driver writes it. ``shared_storage``: the
    workers train in the study directory itself (it must be on a file system every node
    mounts at the same path)."""

    def __init__(self, workers: int | None = None, address: str | None = None,
                 max_retries: int = DEFAULT_MAX_ATTEMPTS - 1,
                 shared_storage: bool = False) -> None:
        from benchmark.common.extras import require_extra

        ray = require_extra("ray")
        self._ray = ray
        self._started_here = not ray.is_initialized()
        if self._started_here:
            # Workers import this checkout (and a study's plugin modules) like the driver.
            paths = os.pathsep.join(path for path in sys.path if path and os.path.isdir(path))
            ray.init(address=address, num_cpus=workers if address is None else None,
                     include_dashboard=False, log_to_driver=False, configure_logging=False,
                     runtime_env={"env_vars": {"PYTHONPATH": paths, "OMP_NUM_THREADS": "1",
                                               "MUJOCO_GL": os.environ.get("MUJOCO_GL",
                                                                           "disable")}})
        cluster_cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers or cluster_cpus
        self.shared_storage = shared_storage
        self._refs: dict[Any, RunJob] = {}
        self._settled: list[RunOutcome] = []
        self._writer: StudyWriter | None = None
        self._actor: Any = None
        if shared_storage:
            self._remote = ray.remote(num_cpus=1, max_retries=max_retries)(execute_run)
            return
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        # On the driver's node: the inbox lives (and dies) with the driver, never with a
        # worker's node. No CPU: it only holds bytes.
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(),
                                              soft=False)
        self._actor = ray.remote(num_cpus=0, scheduling_strategy=here)(
            CheckpointInbox).remote()
        self._writer = StudyWriter(RayInbox(self._actor))
        # A failed ship is retried like a lost node: the retry resumes from the last ship.
        self._remote = ray.remote(num_cpus=1, max_retries=max_retries,
                                  retry_exceptions=[ShipError])(_train_on_ray_worker)

    def submit(self, job: RunJob) -> None:
        if self._writer is None:
            self._refs[self._remote.remote(job)] = job
            return
        settled = self._writer.open(job)
        if settled is not None:
            self._settled.append(settled)
            return
        self._refs[self._remote.remote(job, self._actor)] = job

    def wait(self, timeout_s: float) -> list[RunOutcome]:
        outcomes, self._settled = self._settled, []
        if not self._refs:
            return outcomes
        ready, _ = self._ray.wait(list(self._refs), num_returns=len(self._refs),
                                  timeout=0.0 if outcomes else timeout_s)
        if self._writer is not None:
            self._writer.write_shipped()  # progress of runs still out (their status files)
        for ref in ready:
            job = self._refs.pop(ref)
            try:
                result = self._ray.get(ref)
            except self._ray.exceptions.RayError as error:  # retries exhausted
                reason = f"{type(error).__name__}: {error}"
                outcomes.append(RunOutcome(job.spec.run_id, "failed", reason)
                                if self._writer is None
                                else self._writer.finish(job.spec.run_id, None, reason))
                continue
            outcomes.append(result if self._writer is None
                            else self._writer.finish(job.spec.run_id, result))
        return outcomes

    def close(self) -> None:
        """Cancel the tasks out, write what they shipped, release their runs and stop Ray
        (if started here), whatever of it fails: a dead inbox actor (the writer says so)
        must not leave runs claimed or Ray running."""
        try:
            for ref in self._refs:
                with contextlib.suppress(Exception):
                    self._ray.cancel(ref, force=True)
            self._refs.clear()
            if self._writer is not None:
                self._writer.close()
        finally:
            if self._writer is not None:
                with contextlib.suppress(Exception):  # dead already
                    self._ray.kill(self._actor)
            if self._started_here:
                self._ray.shutdown()


def make_executor(name: str, workers: int | None = None,
                  address: str | None = None, shared_storage: bool = False) -> Executor:
    """``local`` or ``ray`` (``address`` and ``shared_storage`` only for ray)."""
    if name == "local":
        if address is not None:
            raise ValueError("--address is for the ray executor")
        if shared_storage:
            raise ValueError("--shared-storage is for the ray executor (local workers always "
                             "write the study directory themselves)")
        return LocalExecutor(workers)
    if name == "ray":
        return RayExecutor(workers, address, shared_storage=shared_storage)
    raise ValueError(f"unknown executor {name!r}; expected 'local' or 'ray'")
