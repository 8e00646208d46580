"""The evaluation's local workers end with it.

Hydra's joblib launcher runs the episodes on joblib's ``loky`` process pool, whose workers outlive a
leader killed with SIGKILL (they finish their episodes and write into a folder that may belong to the
next run by then). :func:`bind_local_workers` replaces, in the leader's process, joblib's ``loky`` backend
by one whose workers start :func:`datagen.workers.watch_parent`, so they end within a fraction of a second
of the leader, idle or not. Jobs on other launchers (submitit, Ray) also call
:func:`datagen.workers.watch_parent` when their parent is the leader (:mod:`controller.experiment.job`),
and write only while their launch owns the folder (:mod:`controller.experiment.run`).
"""

from __future__ import annotations

import os

from joblib import register_parallel_backend
from joblib._parallel_backends import LokyBackend

from datagen.workers import watch_parent


class LokyEndsWithLeader(LokyBackend):
    """joblib's loky backend whose workers watch the process that configured it."""

    def configure(self, n_jobs=1, parallel=None, **kwargs):
        kwargs.setdefault("initializer", watch_parent)
        kwargs.setdefault("initargs", (os.getpid(),))
        return super().configure(n_jobs=n_jobs, parallel=parallel, **kwargs)


def bind_local_workers() -> None:
    """From now on, ``loky`` in this process (what Hydra's joblib launcher asks for) is
    :class:`LokyEndsWithLeader`."""
    register_parallel_backend("loky", LokyEndsWithLeader)
