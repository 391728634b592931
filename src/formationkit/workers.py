"""Worker processes that never outlive the process that started them.

:func:`die_with_parent` is the guard every child of formationkit arms first (the deployment's
agent processes, the workers of :func:`worker_pool` and of a sweep, :func:`arm_worker`): Linux
sends it ``SIGKILL`` when its parent dies, however the parent ends (``kill -9`` included).

:func:`worker_pool` is a pool of spawned Python processes for independent jobs (``formationkit
reproduce`` runs its sections on one). Each worker arms the guard and loads the user's plugin
files before its first job; it inherits the parent's environment, and with it the persistent
compilation cache (:mod:`formationkit.compilation_cache`). The pool is closed and joined when
the block ends, and its workers are terminated at once when the block ends by an exception
(``Ctrl-C``, a failed job).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
from collections.abc import Iterator
from multiprocessing import get_context

PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int | None) -> bool:
    """Ask Linux to ``SIGKILL`` this process when its parent dies; whether it could.

    If ``parent_pid`` is given and is no longer this process's parent (the parent died before
    the call), the process exits at once with status 1.
    """
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)
    return armed


def arm_worker(parent_pid: int, plugins: tuple[str, ...]) -> None:
    """A pool worker's first steps: the parent-death guard, then the user's plugin files (the
    initializer of a sweep's workers)."""
    die_with_parent(parent_pid)
    from formationkit.registry import load_plugins

    load_plugins(plugins)


def _start_worker(parent_pid: int, plugins: tuple[str, ...]) -> None:
    """:func:`arm_worker`, Ctrl-C left to the parent, which ends the pool."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which ends us
    arm_worker(parent_pid, plugins)


def default_workers(jobs: int) -> int:
    """One worker per core, and no more than there are ``jobs`` (at least 1)."""
    return max(1, min(os.cpu_count() or 1, jobs))


@contextlib.contextmanager
def worker_pool(workers: int) -> Iterator[object]:
    """A ``multiprocessing`` pool of ``workers`` spawned processes (see the module)."""
    from formationkit.registry import loaded_plugins

    pool = get_context("spawn").Pool(
        workers, initializer=_start_worker, initargs=(os.getpid(), loaded_plugins())
    )
    try:
        yield pool
    except BaseException:
        pool.terminate()
        pool.join()
        raise
    pool.close()
    pool.join()
