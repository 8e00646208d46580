"""C code generation of the NMPC's NLP (and of the real-time iteration's functions) and its compile cache.

CasADi generates C for the functions an ``nlpsol`` plugin needs (objective, constraints and their
derivatives), or for a list of functions (:func:`compiled_functions`); the system C compiler builds a
shared library once, kept in a cache directory under a hash of the generated code, the compiler flags
and the CasADi version, so a changed NLP is compiled anew and an unchanged one is loaded at once.
Without a compiler, or when generation or compilation fails, the caller runs the NLP on CasADi's
virtual machine instead.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)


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
        with tempfile.TemporaryDirectory() as tmp:
            c_path = generate(tmp)
            code = c_path.read_bytes()
            key = hashlib.sha256(code + " ".join(flags).encode() + ca.__version__.encode())
            so = cache / f"{name}_{key.hexdigest()[:16]}.so"
            if so.exists():
                return str(so)
            tmp_so = cache / f"{so.name}.{os.getpid()}.tmp"
            log.info("control: compiling %s to %s (once)", name, so)
            subprocess.run(
                [path, *flags, "-shared", "-fPIC", str(c_path), "-o", str(tmp_so)],
                check=True,
                capture_output=True,
            )
            os.replace(tmp_so, so)
            return str(so)
    except (OSError, subprocess.CalledProcessError, RuntimeError) as exc:
        log.warning("control: code generation of %s failed (%s); running it uncompiled", name, exc)
        return None
