"""The evaluation's local workers end with it.

Hydra's joblib launcher runs the episodes on joblib's ``loky`` process pool, whose workers outlive a
leader killed with SIGKILL (they finish their episodes and write into a folder that may belong to the
next run by then). :func:`bind_local_workers` replaces, in the leader's process, joblib's ``loky`` backend
by one whose workers start :func:`datagen.workers.watch_parent`, so they end within a fraction of a second
of the leader, idle or not. Jobs on other launchers (submitit, Ray) also call
:func:`datagen.workers.watch_parent` when their parent is the leader (:mod:`controller.experiment.job`),
and write only while their launch owns the folder (:mod:`controller.experiment.run`).

The workers also start with Ctrl-C ignored (an ignored signal stays ignored through ``exec``), so that
a Ctrl-C at the terminal, which reaches the whole process group, interrupts the leader alone: it says in
one line what the run kept (:func:`controller.experiment.callback.interrupted`) and the workers end with it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading

from joblib import register_parallel_backend
from joblib._parallel_backends import LokyBackend

from datagen.workers import watch_parent


class LokyEndsWithLeader(LokyBackend):
    """joblib's loky backend whose workers watch the process that configured it."""

    def configure(self, n_jobs=1, parallel=None, **kwargs):
        kwargs.setdefault("initializer", init_worker)
        kwargs.setdefault("initargs", (os.getpid(),))
        return super().configure(n_jobs=n_jobs, parallel=parallel, **kwargs)

    def submit(self, func, callback=None):
        """Submit as loky does; the workers it starts for this (on the first submit) ignore Ctrl-C."""
        with sigint_ignored():
            return super().submit(func, callback=callback)


def init_worker(leader: int) -> None:
    """A local worker's start: it ends with ``leader`` (:func:`datagen.workers.watch_parent`), and its
    progress bars take a thread lock instead of tqdm's default inter-process semaphore (a worker that
    ends with its leader exits at once, and would leave that semaphore for the system to clean up)."""
    from tqdm import tqdm

    watch_parent(leader)
    tqdm.set_lock(threading.RLock())


def stop_local_workers() -> None:
    """End the local workers now (after a Ctrl-C of the leader): loky's executor shut down with its
    workers killed, so that nothing of it is left to clean up (and warn about) after the leader exits."""
    from joblib.externals.loky import reusable_executor

    executor = reusable_executor._executor  # the one joblib's loky backend uses; None: none started
    if executor is not None:
        with contextlib.suppress(Exception):
            executor.shutdown(wait=True, kill_workers=True)


@contextlib.contextmanager
def sigint_ignored():
    """SIGINT ignored in this process for the block (the main thread only; elsewhere a no-op): what the
    processes it starts inherit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def bind_local_workers() -> None:
    """From now on, ``loky`` in this process (what Hydra's joblib launcher asks for) is
    :class:`LokyEndsWithLeader`."""
    register_parallel_backend("loky", LokyEndsWithLeader)
