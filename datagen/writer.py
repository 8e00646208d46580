"""The dataset folder written whole: the split files and ``meta.json``, staged beside ``out_dir`` and
swapped in, so an interrupted run leaves the older dataset whole and never a half-written set."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

from datagen.dataset import META_FILE, SPLITS, SplitData, meta_bytes, split_path, write_split


def write_dataset(out_dir: Path, fmt: str, splits: dict[str, SplitData], meta: dict) -> dict:
    """Write ``splits`` in format ``fmt`` and ``meta.json`` into ``out_dir`` (replacing a dataset there).

    ``meta`` describes the content; the file entries (``format``, ``files``, the ``sha256`` of every
    split file and their combined ``digest``) are added here. Returns the complete meta.json content."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    try:
        digests = {}
        for name, data in splits.items():
            path = split_path(stage, name, fmt)
            write_split(path, data, fmt)
            digests[name] = _sha256(path)
        meta = {
            **meta,
            "format": fmt,
            "files": {s: split_path(".", s, fmt).name for s in SPLITS},
            "sha256": digests,
            "digest": hashlib.sha256("".join(digests[s] for s in sorted(digests)).encode()).hexdigest(),
        }
        (stage / META_FILE).write_bytes(meta_bytes(meta))
        os.chmod(stage, 0o755)
        old = None
        if out_dir.exists():
            old = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}"
            os.replace(out_dir, old)
        os.replace(stage, out_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return meta


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
