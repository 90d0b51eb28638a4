"""Where the runs of a suite or a training sweep execute: this machine's processes or Ray.

A backend maps a module-level function over a list of plain, picklable task descriptions
(configs, seeds, paths) and yields ``fn(task)`` for each as it finishes, in completion
order. The function builds whatever it needs (controller, plant, environment) inside the
worker and writes its own files, so results and caches are the same whichever backend
ran them, and a run interrupted on one can be resumed on the other.

- :class:`LocalBackend`: a ``multiprocessing.Pool`` of ``workers`` processes (the default).
  Its workers leave Ctrl-C to the parent, which stops them all at once (queued tasks are
  dropped); a worker exits by itself when its parent dies, even by ``kill -9``.
- :class:`RayBackend`: one Ray task per run (``num_cpus=1``) on the cluster at
  ``address`` (or ``RAY_ADDRESS``; neither: a head started in this process on this
  machine). Ray is the optional extra ``[cluster]``; without it :func:`make_backend`
  raises a :class:`~harness.commands.UsageError` that names the extra. A cluster address
  is checked first: if nothing answers there within ``connect_timeout`` s
  (:data:`CONNECT_TIMEOUT` by default) a UsageError names the address and what to check,
  and Ctrl-C stops the wait.

The command-line switch is ``--executor {local,ray}`` (``--backend``, its old name, is
still accepted). Each worker process that shares the machine with others (a pool of two
or more, every Ray task) runs with one BLAS thread and one torch thread
(:func:`one_thread_per_worker`), so that ``N`` tasks use ``N`` cores.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence

from harness.commands import UsageError

BACKENDS = ("local", "ray")
#: Seconds to wait for a Ray cluster address to answer before giving up.
CONNECT_TIMEOUT = 30.0
#: Environment variables read by the BLAS and OpenMP libraries loaded after the pinning.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
RAY_MISSING = 'Ray is not installed: install the cluster extra, pip install -e ".[cluster]"'


class LocalBackend:
    """Run tasks on ``workers`` processes of this machine.

    Parameters
    ----------
    workers : int
        Worker processes (>= 1).
    """

    name = "local"

    def __init__(self, workers: int):
        if workers < 1:
            raise UsageError(f"--workers must be at least 1, got {workers}")
        self.workers = workers

    def describe(self) -> str:
        return f"{self.workers} local worker process(es)"

    def map_unordered(self, fn: Callable, tasks: Sequence) -> Iterator:
        """Yield ``fn(task)`` for every task, as each finishes.

        Ctrl-C, a failed task or closing the iterator early terminates the workers at once
        and re-raises; tasks that finished have written their own files.
        """
        if not tasks:
            return
        processes = min(self.workers, len(tasks))
        pool = multiprocessing.Pool(processes, _worker_init, (os.getpid(), processes > 1))
        try:
            yield from pool.imap_unordered(fn, tasks)
            pool.close()
            pool.join()
        except BaseException:
            # a second Ctrl-C must not stop the cleanup; the handler is restored after it, so
            # the process (and every child it starts later) takes Ctrl-C again
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                pool.terminate()
                pool.join()
            finally:
                signal.signal(signal.SIGINT, previous)
            raise


def _worker_init(parent: int, shared: bool) -> None:
    """Worker set-up: Ctrl-C and ``kill`` are the parent's to handle, the worker exits
    when its parent dies (even by ``kill -9``), checked twice a second, and, ``shared``
    with other workers, it runs on one thread."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's handler: terminate() ends it
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    if shared:
        one_thread_per_worker()


_THREAD_LIMITS = []  # the threadpoolctl limiter of this process, kept alive


def one_thread_per_worker() -> None:
    """One BLAS/OpenMP thread (threadpoolctl, and the environment for libraries loaded
    later) and one torch thread in this process: with N workers on N cores a second
    thread per worker only waits for a core."""
    from threadpoolctl import threadpool_limits

    for name in THREAD_VARIABLES:
        os.environ[name] = "1"
    _THREAD_LIMITS.append(threadpool_limits(limits=1))
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


def _exit_with_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


class RayBackend:
    """Run each task as a Ray task of one CPU.

    Parameters
    ----------
    address : str, optional
        A running cluster (``ray://host:10001`` or ``host:6379``; default ``RAY_ADDRESS``).
        With neither, ``ray.init()`` starts a local head on this machine, stopped again
        when the map ends.
    connect_timeout : float
        Seconds to wait for ``address`` to accept a connection (checked here, before any
        run); UsageError after that.
    """

    name = "ray"

    def __init__(self, address: str | None = None, connect_timeout: float = CONNECT_TIMEOUT):
        self.ray = import_ray()
        self.address = address or os.environ.get("RAY_ADDRESS") or None
        if self.address and self.address != "auto":
            wait_for_address(self.address, connect_timeout)

    def describe(self) -> str:
        return f"Ray at {self.address}" if self.address else "a local Ray head"

    def map_unordered(self, fn: Callable, tasks: Sequence) -> Iterator:
        """Yield ``fn(task)`` for every task, as each finishes (``ray.wait``)."""
        ray = self.ray
        started_here = not ray.is_initialized()
        if started_here:
            self._init()
        try:
            remote = ray.remote(num_cpus=1)(_call)
            pending = [remote.remote(fn, task) for task in tasks]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            if started_here:
                ray.shutdown()

    def _init(self) -> None:
        """``ray.init``; a RuntimeError of one line where an address answers but is no Ray
        cluster (or refuses this client), instead of Ray's own traceback."""
        try:
            self.ray.init(address=self.address, log_to_driver=False)
        except Exception as error:  # Ray raises ConnectionError, RuntimeError, ValueError...
            first = str(error).strip().splitlines()[0] if str(error).strip() else ""
            raise RuntimeError(
                f"could not join the Ray cluster at {self.address or 'a local head'} "
                f"({type(error).__name__}: {first[:160]}); check that a Ray head runs there "
                "(ray start --head) and that this machine's Ray version matches it"
            ) from None


def _call(fn: Callable, task):
    """``fn(task)``: the one Ray remote function (``fn`` may be a ``functools.partial``),
    on one thread (a Ray task has one CPU)."""
    one_thread_per_worker()
    return fn(task)


def wait_for_address(address: str, timeout: float) -> None:
    """Return once ``host:port`` of ``address`` (``ray://host:port`` or ``host:port``)
    accepts a TCP connection; UsageError if it does not within ``timeout`` s. Tries twice
    a second in this thread, so Ctrl-C (KeyboardInterrupt) ends the wait."""
    host, port = _host_port(address)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=min(2.0, timeout)):
                return
        except OSError as err:
            reason = err.strerror or type(err).__name__
        if time.monotonic() >= deadline:
            raise UsageError(
                f"no Ray cluster answered at {address} within {timeout:g} s ({reason}): "
                "check that the head is running there (ray status) and that the host and "
                "port are right and reachable, or raise --connect-timeout"
            )
        time.sleep(0.5)


def _host_port(address: str) -> tuple[str, int]:
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise UsageError(f"--address {address!r} is not HOST:PORT or ray://HOST:PORT")
    return host.strip("[]"), int(port)


def import_ray():
    """The ``ray`` module, or a UsageError naming the ``[cluster]`` extra."""
    try:
        import ray
    except ImportError:
        raise UsageError(RAY_MISSING) from None
    return ray


def make_backend(
    name: str, workers: int, address: str | None = None, connect_timeout: float = CONNECT_TIMEOUT
):
    """The executor called ``name`` (:data:`BACKENDS`); ``address`` and ``connect_timeout``
    only apply to Ray."""
    if not connect_timeout > 0:
        raise UsageError(f"--connect-timeout must be a positive number of s, got {connect_timeout}")
    if name == "local":
        if address:
            raise UsageError("--address applies only to --executor ray")
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address, connect_timeout)
    raise UsageError(f"unknown executor {name!r}; executors: {', '.join(BACKENDS)}")


def backend_from_args(args, workers: int):
    """The executor of the options :func:`add_backend_arguments` added."""
    return make_backend(args.executor, workers, args.address, args.connect_timeout)


def add_backend_arguments(parser) -> None:
    """``--executor``, ``--address`` and ``--connect-timeout`` on an argparse parser
    (``--workers`` is the caller's); ``--backend`` is accepted for ``--executor``."""
    parser.add_argument(
        "--executor", choices=BACKENDS, default="local", help="where the runs execute"
    )
    # the option's old name, so that commands written before the rename keep working
    parser.add_argument(
        "--backend",
        dest="executor",
        choices=BACKENDS,
        default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster address for --executor ray (default RAY_ADDRESS, else a local head)",
    )
    parser.add_argument(
        "--connect-timeout",
        type=float,
        default=CONNECT_TIMEOUT,
        metavar="S",
        help="seconds to wait for --address to answer before giving up",
    )
