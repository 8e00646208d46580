"""Code from outside the package that a config names by ``_target_``: the evaluation's ``plugins``.

:func:`load_plugins` imports each file of the ``{module: file}`` mapping as the top-level module
``module`` (``constant_acceleration: examples/constant_acceleration.py``), so that ``_target_:
constant_acceleration.ConstantAccelerationPredictor`` resolves in every process that builds it: the
evaluation's leader validating the config, each of its workers, a test, the Gym environment. A mapping
rather than a list, so that the plugins of several config files (``predictor=... planner=...``) merge.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Mapping
from pathlib import Path


def load_plugins(plugins: Mapping[str, str] | None) -> None:
    """Import every file of ``plugins`` (paths relative to the working directory, the repo root) once; a
    one-line ``ValueError`` for a missing file, or a module name another module already has."""
    for name, p in (plugins or {}).items():
        path = Path(str(p)).resolve()
        if not path.is_file() or path.suffix != ".py":
            raise ValueError(f"plugins.{name}: {p} is not a Python file (paths are relative to the repo root)")
        loaded = sys.modules.get(name)
        if loaded is not None:
            if Path(getattr(loaded, "__file__", None) or "").resolve() != path:
                raise ValueError(f"plugins.{name}: the module name '{name}' is taken by {loaded!r}: choose another")
            continue
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
