"""Where a study's simulations run: the local process pool, or a Dask cluster.

Every simulation of a study or batch is an independent, deterministic task, so results do not
depend on the engine or the number of workers; they come back in submission order.

* ``LocalEngine(jobs)``: forked worker processes on this machine (1 = in this process).
* ``DaskEngine(address)``: ``tcp://host:8786`` connects to a running Dask scheduler (workers on
  any number of machines, each with hdpt installed); ``local:N`` starts a LocalCluster of N
  single-threaded worker processes here. The tasks carry the validated configuration, not file
  paths, so workers need no copy of the input files; they do need the output folder if logs are
  written (a shared file system).

``map(fn, items, retries=1, collect=True)`` retries a task that raised once and then returns the
failure as a ``TaskFailure`` in its place, so one bad run does not lose the others. Without
``collect`` the first failure is raised, as the paper's studies want (one table, all or nothing).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import active_children, get_context
from typing import Any, Callable

from hdpt import stop
from hdpt.errors import HdptError, Interrupted, UsageError

Progress = Callable[[int, int], None]
Each = Callable[[int, Any], None]  # called here, in the calling process, with (index, result) as each task finishes


@dataclass(frozen=True)
class TaskFailure:
    """A task that failed on every attempt: the error's kind and message, and how often it was tried."""

    kind: str
    message: str
    attempts: int
    exit_code: int = 1


def _failure(exc: BaseException, attempts: int) -> TaskFailure:
    return TaskFailure(type(exc).__name__, str(exc) or type(exc).__name__, attempts, getattr(exc, "exit_code", 1))


def _interrupted(done: int, total: int) -> Interrupted:
    return Interrupted(
        f"interrupted: {done} of {total} simulations of this stage had finished; "
        "no study file was written (logs of finished runs, if asked for, are complete; a batch resumes from them)"
    )


class LocalEngine:
    """A pool of forked processes on this machine."""

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise UsageError(f"--jobs {jobs}: give at least 1")
        self.jobs = jobs
        self.name = f"local pool, {jobs} process{'es' if jobs > 1 else ''}"

    @property
    def workers(self) -> int:
        return self.jobs

    def close(self) -> None:
        pass

    def map(self, fn: Callable, items: list, progress: Progress | None = None, *, retries: int = 0, collect: bool = False, each: Each | None = None) -> list:
        jobs = max(1, min(self.jobs, len(items)))
        out: list[Any] = [None] * len(items)
        finished = [0]

        def settle(k: int, result: Any) -> None:
            out[k] = result
            if each:
                each(k, result)
            finished[0] += 1
            if progress:
                progress(finished[0], len(items))

        try:
            if jobs == 1:
                for k, it in enumerate(items):
                    for attempt in range(retries + 1):
                        stop.check()
                        try:
                            settle(k, fn(it))
                            break
                        except (Interrupted, KeyboardInterrupt):
                            raise
                        except Exception as exc:
                            if attempt == retries:
                                if not collect:
                                    raise
                                settle(k, _failure(exc, attempt + 1))
                return out
            ex = ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("fork"))
            try:
                pending: dict[Future, tuple[int, int]] = {ex.submit(fn, it): (k, 1) for k, it in enumerate(items)}
                while pending:
                    stop.check()  # honour a stop request at once, not after the next result
                    done, _ = wait(list(pending), timeout=0.2, return_when=FIRST_COMPLETED)
                    for fut in done:
                        k, attempt = pending.pop(fut)
                        err = fut.exception()
                        if err is None:
                            settle(k, fut.result())
                        elif isinstance(err, BrokenProcessPool):
                            raise err
                        elif attempt <= retries:
                            pending[ex.submit(fn, items[k])] = (k, attempt + 1)
                        elif collect:
                            settle(k, _failure(err, attempt))
                        else:
                            raise err
            except BaseException:
                # stopping early: ask the workers to stop too (each ends its run at the next segment,
                # removing its temporary files), instead of waiting for their tasks to finish
                for proc in active_children():
                    if proc.pid is not None:
                        with contextlib.suppress(OSError):
                            os.kill(proc.pid, signal.SIGTERM)
                raise
            finally:
                ex.shutdown(wait=True, cancel_futures=True)
            return out
        except BrokenProcessPool:
            raise Interrupted(
                f"a worker process died (killed?) after {finished[0]} of {len(items)} simulations of this stage; no study file was written"
            ) from None
        except (Interrupted, KeyboardInterrupt):
            raise _interrupted(finished[0], len(items)) from None


def _dask_modules():
    try:
        import distributed
    except ImportError:  # pragma: no cover - distributed is a dependency of hdpt
        raise UsageError("--scheduler needs Dask's distributed package: pip install 'dask[distributed]'") from None
    return distributed


class DaskEngine:
    """Tasks on a Dask cluster: ``tcp://host:port`` of a running scheduler, or ``local:N`` (a LocalCluster here)."""

    def __init__(self, address: str, *, connect_timeout_s: float = 20.0):
        distributed = _dask_modules()
        self.address = address
        self._cluster = None
        if address.startswith("local:"):
            try:
                n = int(address.split(":", 1)[1])
            except ValueError:
                n = 0
            if not 1 <= n <= 256:
                raise UsageError(f"--scheduler {address}: local:N needs a number of workers N within 1–256")
            # one single-threaded worker process per core: the kernel holds the GIL while it runs
            # the workers start with SIGINT ignored (inherited across their exec): a Ctrl-C at the terminal reaches the
            # whole process group, and only this process should act on it (it cancels the tasks and closes the cluster)
            # the scheduler's HTTP server on a free port (":0"): Dask's default 8787 may be taken by another cluster on this
            # machine, and its retry warns (an error under warnings-as-errors) and leaks a socket
            old = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message=r"Port \d+ is already in use", category=UserWarning)
                    self._cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=40)
            finally:
                signal.signal(signal.SIGINT, old)
            self.client = distributed.Client(self._cluster)
        elif address.startswith(("tcp://", "tls://", "ws://", "wss://", "inproc://")):
            self.client = _connect(distributed, address, connect_timeout_s)
        else:
            raise UsageError(f"--scheduler {address!r}: give tcp://host:port of a Dask scheduler or local:N for N local workers")
        self.name = f"Dask {address}"

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {}))

    def close(self) -> None:
        _quiet_shutdown()
        with contextlib.suppress(Exception):
            self.client.close()
        if self._cluster is not None:
            with contextlib.suppress(Exception):
                self._cluster.close()

    def map(self, fn: Callable, items: list, progress: Progress | None = None, *, retries: int = 0, collect: bool = False, each: Each | None = None) -> list:
        distributed = _dask_modules()
        if not items:
            return []
        # pure=False: a task is not skipped as a duplicate of an equal one; the key keeps the order
        futures = self.client.map(fn, items, retries=retries, pure=False)
        index = {f.key: k for k, f in enumerate(futures)}
        out: list[Any] = [None] * len(items)
        finished = 0
        try:
            for fut in distributed.as_completed(futures):
                stop.check()
                k = index[fut.key]
                if fut.status == "error":
                    exc = fut.exception()
                    if not collect:
                        raise exc
                    out[k] = _failure(exc, retries + 1)
                elif fut.status == "cancelled":
                    if not collect:
                        raise Interrupted(f"task {k} of {len(items)} was cancelled by the Dask cluster")
                    out[k] = TaskFailure("Cancelled", "cancelled by the Dask cluster (a worker lost too often?)", retries + 1)
                else:
                    out[k] = fut.result()
                if each:
                    each(k, out[k])
                finished += 1
                if progress:
                    progress(finished, len(items))
        except (Interrupted, KeyboardInterrupt):
            _quiet_shutdown()  # Dask's event loop may log a cancelled callback's traceback while it stops
            with contextlib.suppress(Exception):
                self.client.cancel(futures)
            raise _interrupted(finished, len(items)) from None
        except HdptError:
            self.client.cancel(futures)
            raise
        return out


def _quiet_shutdown() -> None:
    """Silence Dask's and tornado's loggers for the rest of an interrupted command: what they log while
    the cluster stops (a cancelled callback racing the shutdown) is no news to the user, and a
    traceback on the terminal would read as a crash."""
    import logging

    for name in ("distributed", "tornado", "tornado.application", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def _connect(distributed, address: str, timeout_s: float):
    """A client of the scheduler at ``address``, or a UsageError within ``timeout_s``. The connection is made
    in a thread that this one waits for with a hard limit: a server that accepts the TCP connection but
    never speaks Dask's protocol (an HTTP server, a wrong port) would otherwise hold the handshake for ever,
    deaf to Ctrl-C and SIGTERM."""
    import threading

    box: dict[str, Any] = {}

    def attempt() -> None:
        try:
            box["client"] = distributed.Client(address, timeout=timeout_s)
        except BaseException as exc:  # handed to the waiting thread
            box["error"] = exc

    t = threading.Thread(target=attempt, name="hdpt-dask-connect", daemon=True)
    t.start()
    t0 = time.monotonic()
    while t.is_alive() and time.monotonic() - t0 < timeout_s + 2.0:
        t.join(0.1)
        stop.check()  # SIGTERM or Ctrl-C while connecting: stop here
    if "client" in box:
        return box["client"]
    if "error" in box:
        raise UsageError(f"--scheduler {address}: cannot reach the Dask scheduler: {box['error']}") from None
    raise UsageError(f"--scheduler {address}: no Dask scheduler answered within {timeout_s:g} s (is it the scheduler's address and port?)")


def make_engine(scheduler: str | None, jobs: int) -> LocalEngine | DaskEngine:
    """``--scheduler`` (Dask) if given, else the local pool of ``--jobs`` processes."""
    return DaskEngine(scheduler) if scheduler else LocalEngine(jobs)


def wait_for_workers(engine: LocalEngine | DaskEngine, n: int, timeout_s: float = 60.0) -> None:
    """A Dask cluster's workers come up after the client; wait until ``n`` are there."""
    if isinstance(engine, DaskEngine):
        t0 = time.monotonic()
        while engine.workers < n and time.monotonic() - t0 < timeout_s:
            time.sleep(0.1)
