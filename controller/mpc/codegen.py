"""C code generation of the NMPC's NLP (and of the real-time iteration's functions) and its compile cache.

CasADi generates C for the functions an ``nlpsol`` plugin needs (objective, constraints and their
derivatives), or for a list of functions (:func:`compiled_functions`); the system C compiler builds a
shared library once, kept in a cache directory under a hash of the generated code, the compiler flags
and the CasADi version, so a changed NLP is compiled anew and an unchanged one is loaded at once.
Without a compiler, or when generation or compilation fails, the caller runs the NLP on CasADi's
virtual machine instead.

A cache entry is trusted by its content, not its name: the library's size and SHA-256 are recorded
beside it when it is compiled (``<library>.json``), and an entry whose library does not match them (a
truncated copy, a kill while it was written) is compiled anew. The compiler runs as a child that the
system ends when the process that started it dies (``PR_SET_PDEATHSIG``), and the generated C and the
half-written library live under names carrying the process id, so that a later compile removes what a
killed process left (:func:`clean_stale`).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
"""``prctl`` option (Linux): the signal the calling process gets when its parent dies."""
GEN_PREFIX = ".gen-"
"""Prefix of a compile's temporary folder in the cache (``.gen-<pid>-<random>``, the generated C)."""
_STALE = re.compile(r"^(?:\.gen-(?P<gen>\d+)-.+|.+\.so(?:\.json)?\.(?P<tmp>\d+)\.tmp)$")
"""A compile's temporary folder or half-written library, with the compiling process's id."""


def _die_with_parent() -> None:
    """In the compiler's child process before it runs: SIGKILL when the process that started it dies."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(cache: Path) -> list[str]:
    """Remove the temporary folders and half-written libraries that compiles of processes no longer
    running left in ``cache``; returns their names."""
    gone = []
    for p in cache.iterdir() if cache.is_dir() else ():
        m = _STALE.match(p.name)
        if m is None or _alive(int(m["gen"] or m["tmp"])):
            continue
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        gone.append(p.name)
    return gone


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def record_path(so: Path) -> Path:
    """Where a cached library's size and SHA-256 are recorded."""
    return so.with_name(so.name + ".json")


def cached_ok(so: Path) -> bool:
    """Whether the cache entry ``so`` is the library that was compiled: its size and SHA-256 those
    recorded beside it."""
    try:
        rec = json.loads(record_path(so).read_text())
        return so.stat().st_size == int(rec["size"]) and _digest(so) == rec["sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        return False


def compiled_nlp(
    name: str, plugin: str, nlp: dict, opts: dict, compiler: str, flags: Sequence[str], cache_dir: str
) -> str | None:
    """The path of a shared library with the C code of ``nlp``'s functions, or None (run uncompiled).

    ``plugin`` and ``opts``: the ``casadi.nlpsol`` solver that will load the library; ``compiler`` (found
    on PATH) and ``flags`` compile it; ``cache_dir`` keeps it, named after a hash of the code, the flags
    and the CasADi version.
    """

    def generate(tmp: str) -> Path:
        # a solver of the same plugin emits exactly the functions it needs (nlp_f, nlp_jac_g, ...)
        gen = ca.nlpsol(name, plugin, nlp, opts)
        with contextlib.chdir(tmp):  # CasADi writes the file into the working directory
            return Path(tmp) / gen.generate_dependencies(f"{name}.c", {"with_header": False})

    return _compiled(name, generate, compiler, flags, cache_dir)


def compiled_functions(
    name: str, functions: Sequence[ca.Function], compiler: str, flags: Sequence[str], cache_dir: str
) -> str | None:
    """The path of a shared library with the C code of ``functions`` (load each with
    ``casadi.external(f.name(), path)``), or None (run them uncompiled); cached as :func:`compiled_nlp`."""

    def generate(tmp: str) -> Path:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for fn in functions:
            gen.add(fn)
        with contextlib.chdir(tmp):
            return Path(tmp) / gen.generate()

    return _compiled(name, generate, compiler, flags, cache_dir)


def _compiled(
    name: str, generate: Callable[[str], Path], compiler: str, flags: Sequence[str], cache_dir: str
) -> str | None:
    """Generate C into a temporary folder (``generate(tmp)`` returns the file), then compile it once into
    ``cache_dir`` under a hash of the code, the flags and the CasADi version; None when that fails."""
    path = shutil.which(compiler)
    if path is None:
        log.warning("control: no C compiler %r found; running %s uncompiled", compiler, name)
        return None
    cache = Path(os.path.expanduser(cache_dir))
    try:
        cache.mkdir(parents=True, exist_ok=True)
        clean_stale(cache)
        with tempfile.TemporaryDirectory(prefix=f"{GEN_PREFIX}{os.getpid()}-", dir=cache) as tmp:
            c_path = generate(tmp)
            code = c_path.read_bytes()
            key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode())
            so = cache / f"{name}_{key.hexdigest()[:16]}.so"
            if so.exists() and cached_ok(so):
                return str(so)
            if so.exists():
                log.warning("control: cached %s does not match its recorded digest; compiling it anew", so)
            tmp_so = cache / f"{so.name}.{os.getpid()}.tmp"
            log.info("control: compiling %s to %s (once)", name, so)
            try:
                subprocess.run(
                    [path, *flags, "-shared", "-fPIC", str(c_path), "-o", str(tmp_so)],
                    check=True,
                    capture_output=True,
                    preexec_fn=_die_with_parent,
                )
                record = {"size": tmp_so.stat().st_size, "sha256": _digest(tmp_so)}
                os.replace(tmp_so, so)
            finally:
                tmp_so.unlink(missing_ok=True)
            tmp_record = cache / f"{so.name}.json.{os.getpid()}.tmp"
            tmp_record.write_text(json.dumps(record) + "\n")
            os.replace(tmp_record, record_path(so))  # after the library: a reader never trusts a stale one
            return str(so)
    except (OSError, subprocess.CalledProcessError, RuntimeError) as exc:
        log.warning("control: code generation of %s failed (%s); running it uncompiled", name, exc)
        return None
