"""Output files and folders that a reader can trust.

- :func:`atomic_write`: write to a temporary name beside the target, then rename, so a reader never sees
  a half-written file and a failed write leaves the older file in place. The one implementation the
  exporters, the evaluation's episode files and its reports use.
- :func:`replace_dir`: the same for a whole folder (a dataset): staged beside it and swapped in (a
  symbolic link to a folder is written through: its target is replaced, beside the target, and the link
  stays). The stage is named after the process that fills it (``.<name>.partial-<pid>@<host>-<random>``),
  so that a later run removes the stages of dead processes (:func:`clean_stale_stages`) and puts back a
  folder that a kill left moved aside.
- :func:`output_dir_problem`, :func:`output_file_problem`: why an output path cannot be written, checked
  before any work starts (a one-line reason, or None).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


class OutputError(ValueError):
    """An output path that cannot be written (one line naming the config key and the path)."""


STAGE = "partial"
"""Middle part of a staged folder's name (``.<name>.partial-<pid>@<host>-<random>``)."""
MOVED_ASIDE = "old"
"""Middle part of the name of the folder being replaced, while the stage takes its place
(``.<name>.old-<pid>@<host>``)."""
_OWNER = {
    STAGE: re.compile(r"^(?P<pid>\d+)@(?P<host>.+)-[a-z0-9_]{8}$"),  # mkdtemp's 8 random characters
    MOVED_ASIDE: re.compile(r"^(?P<pid>\d+)@(?P<host>.+)$"),
}


def atomic_write(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """``write(tmp_name)`` fills a temporary file beside ``path``, which then replaces ``path``.
    The file gets the usual permissions (the umask's), not mkstemp's 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _owner_tag() -> str:
    return f"{os.getpid()}@{socket.gethostname()}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def clean_stale_stages(path: str | os.PathLike) -> list[str]:
    """Remove the staged folders of ``path`` that processes of this host left when they died, and put
    back a folder that such a process had moved aside to swap its stage in (a kill between the two
    renames). Stages of live processes, and of other hosts, are left alone; a link is followed, as
    :func:`replace_dir` follows it. Returns one line per action."""
    path = Path(path)
    if path.is_symlink():
        path = path.resolve()
    if not path.parent.is_dir():
        return []
    host = socket.gethostname()
    done = []
    for entry in sorted(path.parent.iterdir()):
        for kind in (STAGE, MOVED_ASIDE):
            prefix = f".{path.name}.{kind}-"
            if not entry.name.startswith(prefix) or not entry.is_dir():
                continue
            m = _OWNER[kind].match(entry.name[len(prefix) :])
            if m is None or m["host"] != host or _pid_alive(int(m["pid"])):
                continue
            if kind == MOVED_ASIDE and not path.exists():
                os.replace(entry, path)
                done.append(
                    f"restored '{path}' from '{entry.name}', left by a process that died (pid {m['pid']})"
                )
            else:
                shutil.rmtree(entry, ignore_errors=True)
                done.append(f"removed '{entry}', left by a process that died (pid {m['pid']})")
    return done


def replace_dir(path: str | os.PathLike, fill: Callable[[Path], T]) -> T:
    """``fill(stage)`` writes a folder staged beside ``path``, which then replaces ``path`` whole: a reader
    never sees a half-written folder, and a failed or interrupted ``fill`` leaves the older one (or none)
    in place, removing the stage and any parent folder it had to create. Stale stages of dead processes
    are removed first (:func:`clean_stale_stages`). A symbolic link (to a folder, or dangling) is followed:
    the folder it names is replaced, staged beside that folder, and the link is left as it is.
    Returns what ``fill`` returns."""
    path = Path(path)
    if path.is_symlink():
        path = path.resolve()  # write through: the target is the folder to replace, atomically there
        if path.exists() and not path.is_dir():
            raise OutputError(f"'{path}' (where the link points) is not a folder: choose another out_dir=")
    clean_stale_stages(path)
    created = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    path.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.{STAGE}-{_owner_tag()}-", dir=path.parent))
    old = None
    try:
        result = fill(stage)
        os.chmod(stage, 0o777 & ~_umask())
        if path.exists():
            old = path.parent / f".{path.name}.{MOVED_ASIDE}-{_owner_tag()}"
            os.replace(path, old)
        os.replace(stage, path)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        if old is not None and not path.exists():
            os.replace(old, path)
            old = None
        for p in created:  # innermost first
            with contextlib.suppress(OSError):
                p.rmdir()
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return result


def _nearest_existing(path: Path) -> Path:
    probe = path
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    return probe


def output_dir_problem(path: str | os.PathLike, key: str) -> str | None:
    """Why the config key ``key`` = ``path`` cannot be an output folder, in one line (None: it can): the
    folder, or the nearest existing folder above it, must be a directory this process can create files
    in. Checked by creating (and removing) a temporary file there, which gives the system's own reason
    (a read-only file system, a full disk's inodes, permissions), and with ``os.access``."""
    path = Path(path)
    probe = _nearest_existing(path.absolute())
    if not probe.is_dir():
        if probe == path.absolute():
            return f"{key} '{path}' exists and is not a directory: choose another {key}="
        return f"{key} '{path}' is under '{probe}', which is a file: choose another {key}="
    reason = None
    try:
        tempfile.TemporaryFile(dir=probe).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
    if reason is None and not os.access(probe, os.W_OK | os.X_OK):
        reason = "permission denied"
    if reason is not None:
        where = "" if probe == path.absolute() else f" ('{probe}' is not)"
        return f"{key} '{path}' is not writable{where}: {reason}; choose another {key}="
    return None


def output_file_problem(path: str | os.PathLike, key: str) -> str | None:
    """Why the config key ``key`` = ``path`` cannot be written as a file, in one line (None: it can)."""
    path = Path(path)
    if path.is_dir():
        return f"{key} '{path}' is a directory: give a file name, e.g. {key}={path / 'out'}"
    problem = output_dir_problem(path.parent, key)
    if problem is not None:
        return problem.replace(f"{key} '{path.parent}'", f"{key} '{path}': its folder '{path.parent}'", 1)
    if path.exists() and not os.access(path, os.W_OK):
        return f"{key} '{path}' is not writable: permission denied; choose another {key}="
    return None
