"""The dataset folder written whole: the split files and ``meta.json``, staged beside ``out_dir`` and
swapped in (:func:`datagen.files.replace_dir`), so an interrupted run leaves the older dataset whole and
never a half-written set. Only a folder that holds nothing but a dataset's files is replaced: anything
else in it (a user's notes) makes the write fail with one line, the folder untouched."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from datagen.dataset import (
    FORMATS,
    META_FILE,
    SPLITS,
    SplitData,
    file_sha256,
    meta_bytes,
    split_path,
    write_split,
)
from datagen.files import replace_dir

DATASET_FILES = frozenset({META_FILE, *(split_path(".", s, f).name for s in SPLITS for f in FORMATS)})
"""The names a dataset folder holds: ``meta.json`` and the split files of either format."""


class ForeignFilesError(ValueError):
    """The output folder holds files that no dataset writer wrote (one line naming them)."""


def foreign_files(out_dir: Path) -> list[str]:
    """The entries of ``out_dir`` that are not a dataset's files (:data:`DATASET_FILES`), sorted."""
    if not out_dir.is_dir():
        return []
    return sorted(p.name for p in out_dir.iterdir() if p.name not in DATASET_FILES or not p.is_file())


def foreign_files_problem(out_dir: Path) -> str | None:
    """Why ``out_dir`` may not be replaced by a dataset, in one line (None: it may): it holds other files,
    or it is not empty and holds no ``meta.json`` (split files of unknown origin, e.g. a downloaded set)."""
    others = foreign_files(out_dir)
    if others:
        shown = ", ".join(others[:3]) + (f" and {len(others) - 3} more" if len(others) > 3 else "")
        return (
            f"out_dir '{out_dir}' holds files no dataset writer wrote ({shown}): refusing to replace it; "
            "move them or choose another out_dir="
        )
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / META_FILE).exists():
        return (
            f"out_dir '{out_dir}' is not empty and holds no dataset (no {META_FILE}): "
            "refusing to replace it, choose another out_dir="
        )
    return None


def write_dataset(out_dir: Path, fmt: str, splits: dict[str, SplitData], meta: dict) -> dict:
    """Write ``splits`` in format ``fmt`` and ``meta.json`` into ``out_dir`` (replacing a dataset there).

    ``meta`` describes the content; the file entries (``format``, ``files``, the ``sha256`` of every
    split file and their combined ``digest``) are added here. Returns the complete meta.json content.
    Raises :class:`ForeignFilesError` if ``out_dir`` holds anything else by the time the files are ready."""

    def fill(stage: Path) -> dict:
        digests = {}
        for name, data in splits.items():
            path = split_path(stage, name, fmt)
            write_split(path, data, fmt)
            digests[name] = file_sha256(path)
        full = {
            **meta,
            "format": fmt,
            "files": {s: split_path(".", s, fmt).name for s in SPLITS},
            "sha256": digests,
            "digest": hashlib.sha256("".join(digests[s] for s in sorted(digests)).encode()).hexdigest(),
        }
        (stage / META_FILE).write_bytes(meta_bytes(full))
        problem = foreign_files_problem(out_dir)  # again: a file may have appeared while writing
        if problem is not None:
            raise ForeignFilesError(problem)
        return full

    return replace_dir(out_dir, fill)


def dataset_digest(out_dir: Path) -> str | None:
    """The ``digest`` the dataset in ``out_dir`` records in its meta.json (None: no readable dataset)."""
    try:
        meta = json.loads((Path(out_dir) / META_FILE).read_text())
    except (OSError, ValueError):
        return None
    return meta.get("digest") if isinstance(meta, dict) else None


def interrupted_state(out_dir: Path, digest_before: str | None) -> str:
    """What an interrupted writer left in ``out_dir`` (one clause), from the dataset digest it found there
    at its start (:func:`dataset_digest`): the folder is replaced whole or not at all."""
    now = dataset_digest(out_dir)
    if now is not None and now != digest_before:
        return f"the new dataset in '{out_dir}' is complete (it was written before the interrupt)"
    if now is not None:
        return f"'{out_dir}' keeps its older dataset, untouched; nothing new was written"
    if Path(out_dir).exists():
        return f"'{out_dir}' is as it was; nothing was written"
    return f"nothing was written ('{out_dir}' was not created)"
