"""Worker processes that end with the process that started them.

A process pool's workers outlive a parent killed with SIGKILL: nothing tells them, so they finish (or
wait for) their work and write files for a run that no longer exists. :func:`watch_parent`, run in a
worker (a pool's ``initializer``, or at the start of a job), starts a daemon thread that ends the worker
as soon as its parent is gone (its parent process id changes once it is re-parented). The recorder's
process pool (:mod:`datagen.job`) and the evaluation's joblib (loky) workers (:mod:`controller.experiment`)
use it.
"""

from __future__ import annotations

import os
import threading
import time

POLL_S = 0.2
"""s between two looks at the parent process id."""
EXIT_STATUS = 70
"""Exit status of a worker whose parent is gone."""

_watched: int | None = None
_lock = threading.Lock()


def watch_parent(parent: int | None = None, poll_s: float = POLL_S) -> bool:
    """End this process (``os._exit``) within ``poll_s`` of its parent's death; once per process.
    ``parent``: the process id the parent must have (the pool's owner), so that a worker whose parent
    died before the watch began ends at once; None: the current parent. Returns True if this call
    started the watch."""
    global _watched
    with _lock:
        if _watched == os.getpid():
            return False
        if parent is None:
            parent = os.getppid()
        elif os.getppid() != parent:
            os._exit(EXIT_STATUS)
        _watched = os.getpid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        os._exit(EXIT_STATUS)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()
    return True
