"""A split's ``traj`` table kept on disk while it is built, so that a dataset larger than memory is written
in bounded memory (the six NGSIM periods hold a few GB of rows).

:class:`TrajSpool` takes the rows block by block (one period at a time), each block stored column by column
in one file; the dataset writers (:func:`datagen.dataset.write_split`) read it back in pieces: column-major
for ``.mat`` (MATLAB's order), row-major for ``.npz``. The files are the same bytes as those of the table
held in memory. The counts meta.json reports (rows, vehicles, maneuver classes) are gathered as rows
arrive.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from datagen.dataset import TRAJ_COLUMNS
from datagen.labels import BRAKING, KEEP, LEFT_CHANGE, NORMAL, RIGHT_CHANGE

ITEM_BYTES = 8
"""bytes per value (float64)."""
CHUNK_BYTES = 64 << 20
"""bytes: the most a piece read back or appended at once holds (bounds the memory of a write)."""
_LAT = {"keep": KEEP, "left": LEFT_CHANGE, "right": RIGHT_CHANGE}
_LON = {"normal": NORMAL, "braking": BRAKING}


class TrajSpool:
    """``traj`` rows of one split appended block by block into ``path`` (each block column-major)."""

    def __init__(self, path: Path, n_cols: int):
        self.path = Path(path)
        self.n_cols = n_cols
        self.blocks: list[tuple[int, int]] = []  # (byte offset, rows) of each block
        self.lat = dict.fromkeys(_LAT, 0)
        self.lon = dict.fromkeys(_LON, 0)
        self.vehicles = 0
        self.path.write_bytes(b"")

    @property
    def shape(self) -> tuple[int, int]:
        return (sum(n for _, n in self.blocks), self.n_cols)

    def __len__(self) -> int:
        return self.shape[0]

    def append(self, traj: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Append ``traj[rows]`` (every row if ``rows`` is None) as one block. Every (dsId, vehId) of a
        block must be new to the spool (blocks are datasets): the vehicle count adds up."""
        if traj.ndim != 2 or traj.shape[1] != self.n_cols:
            raise ValueError(f"traj block of shape {traj.shape}, expected (n, {self.n_cols})")
        rows = np.arange(len(traj)) if rows is None else np.asarray(rows)
        if rows.dtype == bool:
            rows = np.flatnonzero(rows)
        offset = self.path.stat().st_size
        with open(self.path, "ab") as f:
            for c in range(self.n_cols):
                traj[rows, c].tofile(f)
        self.blocks.append((offset, len(rows)))
        lat, lon = traj[rows, TRAJ_COLUMNS.index("lat")], traj[rows, TRAJ_COLUMNS.index("lon")]
        for name, k in _LAT.items():
            self.lat[name] += int(np.sum(lat == k))
        for name, k in _LON.items():
            self.lon[name] += int(np.sum(lon == k))
        self.vehicles += len(np.unique(traj[rows, :2], axis=0)) if len(rows) else 0

    def counts(self) -> dict:
        """:func:`datagen.job.class_counts` of the whole table."""
        return {"lat": dict(self.lat), "lon": dict(self.lon)}

    def column_major(self) -> Iterator[bytes]:
        """The table's bytes in MATLAB's (column-major) order, in pieces of at most :data:`CHUNK_BYTES`."""
        with open(self.path, "rb") as f:
            for c in range(self.n_cols):
                for offset, n in self.blocks:
                    f.seek(offset + c * n * ITEM_BYTES)
                    left = n * ITEM_BYTES
                    while left:
                        piece = f.read(min(left, CHUNK_BYTES))
                        left -= len(piece)
                        yield piece

    def row_major(self) -> Iterator[np.ndarray]:
        """The table's rows in order, as C-contiguous float64 pieces of at most :data:`CHUNK_BYTES`."""
        step = max(1, CHUNK_BYTES // (self.n_cols * ITEM_BYTES))
        with open(self.path, "rb") as f:
            for offset, n in self.blocks:
                for r0 in range(0, n, step):
                    k = min(step, n - r0)
                    piece = np.empty((k, self.n_cols))
                    for c in range(self.n_cols):
                        f.seek(offset + (c * n + r0) * ITEM_BYTES)
                        piece[:, c] = np.fromfile(f, dtype=np.float64, count=k)
                    yield piece
