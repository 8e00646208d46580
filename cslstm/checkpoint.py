"""Training checkpoints that a resume can trust: where and how Lightning's checkpoint files are written.

- :class:`AtomicCheckpointIO`: Lightning's ``TorchCheckpointIO`` writing each file through
  :func:`datagen.files.atomic_write` (a temporary name in the checkpoint's own folder, then a rename),
  instead of Lightning's fsspec transaction, which stages the file in ``TMPDIR`` and moves it: across
  file systems that move is an in-place copy, which a kill leaves truncated (a 0-byte ``last.ckpt``).
- ``last.ckpt`` is written by its own ``ModelCheckpoint`` (conf/train.yaml ``last_checkpoint``: no
  monitor, every epoch or every N steps). Lightning's ``save_last`` of the best-checkpoint callback
  writes it only in a step where that callback saved, i.e. when the monitored score improved, so
  ``ckpt_path=last`` would resume from the last best epoch instead of the last one.
- :func:`foreign_checkpoints_problem`: a fresh run (no ``ckpt_path``) into a folder that holds another
  run's checkpoints is refused in one line unless ``ckpt_overwrite=true``.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from datagen.files import atomic_write

CHECKPOINT_SUFFIX = ".ckpt"
"""Lightning's checkpoint file extension (``ModelCheckpoint.FILE_EXTENSION``)."""


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoints written whole or not at all, staged beside the target (see the module docstring)."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        atomic_write(path, lambda tmp: torch.save(checkpoint, tmp))


def run_checkpoint_names(callbacks_cfg: list) -> list[str]:
    """The file names the run's ``ModelCheckpoint`` configs write (``<filename>.ckpt``)."""
    return [f"{c.filename}{CHECKPOINT_SUFFIX}" for c in callbacks_cfg]


def foreign_checkpoints_problem(
    ckpt_dir: str | os.PathLike, names: list[str], resume: bool, overwrite: bool
) -> str | None:
    """Why a run may not start writing ``names`` into ``ckpt_dir``, in one line (None: it may): a fresh
    run (``resume`` false) finds checkpoints of another run there and ``overwrite`` is not set."""
    if resume or overwrite:
        return None
    found = [n for n in names if (Path(ckpt_dir) / n).is_file()]
    if not found:
        return None
    return (
        f"ckpt_dir '{ckpt_dir}' holds another run's checkpoints ({', '.join(found)}): resume it with "
        "ckpt_path=last, replace them with ckpt_overwrite=true, or choose another ckpt_dir="
    )


def remove_checkpoints(ckpt_dir: str | os.PathLike, names: list[str]) -> None:
    """Remove the run's own checkpoint names from ``ckpt_dir`` (a fresh run with ``ckpt_overwrite=true``,
    so that a file of the older run never stands beside the new run's)."""
    for n in names:
        with contextlib.suppress(FileNotFoundError):
            (Path(ckpt_dir) / n).unlink()
