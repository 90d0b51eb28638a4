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
  raises a :class:`~harness.commands.UsageError` that names the extra.

Each worker should call ``torch.set_num_threads(1)`` itself (the task functions of the
suite and the sweep do), so that ``N`` tasks use ``N`` cores.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence

from harness.commands import UsageError

BACKENDS = ("local", "ray")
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
        pool = multiprocessing.Pool(min(self.workers, len(tasks)), _worker_init, (os.getpid(),))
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


def _worker_init(parent: int) -> None:
    """Worker set-up: Ctrl-C is the parent's to handle, and the worker exits when its
    parent dies (even by ``kill -9``), checked twice a second."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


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
    """

    name = "ray"

    def __init__(self, address: str | None = None):
        self.ray = import_ray()
        self.address = address or os.environ.get("RAY_ADDRESS") or None

    def describe(self) -> str:
        return f"Ray at {self.address}" if self.address else "a local Ray head"

    def map_unordered(self, fn: Callable, tasks: Sequence) -> Iterator:
        """Yield ``fn(task)`` for every task, as each finishes (``ray.wait``)."""
        ray = self.ray
        started_here = not ray.is_initialized()
        if started_here:
            ray.init(address=self.address, log_to_driver=False)
        try:
            remote = ray.remote(num_cpus=1)(_call)
            pending = [remote.remote(fn, task) for task in tasks]
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        finally:
            if started_here:
                ray.shutdown()


def _call(fn: Callable, task):
    """``fn(task)``: the one Ray remote function (``fn`` may be a ``functools.partial``)."""
    return fn(task)


def import_ray():
    """The ``ray`` module, or a UsageError naming the ``[cluster]`` extra."""
    try:
        import ray
    except ImportError:
        raise UsageError(RAY_MISSING) from None
    return ray


def make_backend(name: str, workers: int, address: str | None = None):
    """The backend called ``name`` (:data:`BACKENDS`); ``address`` only applies to Ray."""
    if name == "local":
        if address:
            raise UsageError("--address applies only to --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address)
    raise UsageError(f"unknown backend {name!r}; backends: {', '.join(BACKENDS)}")


def add_backend_arguments(parser) -> None:
    """``--backend`` and ``--address`` on an argparse parser (``--workers`` is the caller's)."""
    parser.add_argument(
        "--backend", choices=BACKENDS, default="local", help="where the runs execute"
    )
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster address for --backend ray (default RAY_ADDRESS, else a local head)",
    )
