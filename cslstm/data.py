"""Samples of the NGSIM-style tables as whole, vectorised batches (``conf/data/*.yaml``).

Everything per-sample is prepared once, with array operations, when a split is loaded
(:func:`build_index`): the data column of every target's anchor frame (``Tracks.find`` + frame offset),
the end of its track, and a CSR list of its usable neighbours (their anchor column and grid cell).
A batch is then pure fancy indexing into one ``(total, 2)`` array of positions
(:meth:`TrajectoryBatches.__getitem__` takes a whole array of sample ids), and the sampler yields whole
batches, so the DataLoader's collate has nothing to do.

Samples follow the reference (Deo & Trivedi's ``ngsimDataset``): history = frames ``t - t_h .. t`` every
``d_s`` frames (``t_h / d_s + 1`` points), future = frames ``t + d_s .. t + t_f`` every ``d_s`` (cut at the
track's end; a mask marks the valid points), both relative to the target's position at ``t``; a
neighbour is used when its track covers ``t - t_h .. t`` (a neighbour without full history is dropped,
as there). Rows whose target lacks ``t_h`` frames of history or ``d_s`` frames of future are skipped.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import lightning.pytorch as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from datagen.dataset import (
    N_TRAJ_META,
    UNIT_TO_M,
    DatasetError,
    SplitData,
    detect_format,
    load_meta,
    load_split,
    split_path,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Windows:
    """Sample geometry in frames."""

    t_h: int = 30
    t_f: int = 50
    d_s: int = 2

    def __post_init__(self) -> None:
        if self.d_s < 1 or self.t_h < self.d_s or self.t_f < self.d_s:
            raise ValueError(
                f"need d_s >= 1 and t_h, t_f >= d_s, got t_h={self.t_h} t_f={self.t_f} d_s={self.d_s}"
            )
        if self.t_h % self.d_s or self.t_f % self.d_s:
            raise ValueError(f"t_h={self.t_h} and t_f={self.t_f} must be multiples of d_s={self.d_s}")

    @property
    def hist_len(self) -> int:
        return self.t_h // self.d_s + 1

    @property
    def fut_len(self) -> int:
        return self.t_f // self.d_s

    @property
    def hist_offsets(self) -> np.ndarray:
        return np.arange(-self.t_h, 1, self.d_s, dtype=np.int64)

    @property
    def fut_offsets(self) -> np.ndarray:
        return np.arange(self.d_s, self.t_f + 1, self.d_s, dtype=np.int64)


@dataclass
class SampleIndex:
    """Per-sample index arrays of one split (see the module docstring)."""

    rows: np.ndarray  # (S,) row of traj
    col: np.ndarray  # (S,) data column of the anchor frame
    last_col: np.ndarray  # (S,) data column of the track's last frame
    lat: np.ndarray  # (S,) 0 keep, 1 left, 2 right
    lon: np.ndarray  # (S,) 0 normal, 1 braking
    nbr_ptr: np.ndarray  # (S + 1,) CSR pointers into nbr_col / nbr_cell
    nbr_col: np.ndarray  # (P,) data column of the neighbour at the anchor frame
    nbr_cell: np.ndarray  # (P,) flat grid index
    n_dropped_rows: int = 0
    n_missing_nbrs: int = 0
    n_short_nbrs: int = 0

    def __len__(self) -> int:
        return len(self.rows)


def build_index(split: SplitData, win: Windows, grid_cells: int, path: str = "") -> SampleIndex:
    """Vectorised sample index of a split (see the module docstring); ``path`` names the file in errors."""
    traj, tracks = split.traj, split.tracks
    if split.grid_size != 3 * grid_cells:
        raise DatasetError(
            f"'{path}': traj has {split.grid_size} grid columns, the config expects 3 x {grid_cells} = "
            f"{3 * grid_cells} (a dataset recorded with another grid? set data=... / data.grid)"
        )
    if not np.all(np.isfinite(traj[:, :N_TRAJ_META])) or not np.all(np.isfinite(tracks.data)):
        raise DatasetError(f"corrupt dataset file '{path}': non-finite values in traj or tracks")
    ds = traj[:, 0].astype(np.int64)
    veh = traj[:, 1].astype(np.int64)
    frame = traj[:, 2].astype(np.int64)
    lat = traj[:, 6].astype(np.int64) - 1
    lon = traj[:, 7].astype(np.int64) - 1
    if len(traj) and (lat.min() < 0 or lat.max() > 2 or lon.min() < 0 or lon.max() > 1):
        raise DatasetError(f"corrupt dataset file '{path}': maneuver labels outside lat 1..3 / lon 1..2")
    data = tracks.data
    if len(tracks) == 0:
        raise DatasetError(f"corrupt dataset file '{path}': it holds no tracks")

    def anchor(track_row: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ok, column, offset) of ``frames`` in the tracks ``track_row`` (-1: no track)."""
        tr = np.maximum(track_row, 0)
        start = tracks.start[tr]
        off = frames - data[0, start].astype(np.int64)
        ok = (track_row >= 0) & (off >= 0) & (off < tracks.length[tr])
        col = np.where(ok, start + off, 0)
        ok &= data[0, col].astype(np.int64) == frames
        return ok, col, off

    ti = tracks.find(ds, veh)
    ok, col, off = anchor(ti, frame)
    tr = np.maximum(ti, 0)
    last_col = tracks.start[tr] + tracks.length[tr] - 1
    keep = ok & (off >= win.t_h) & (col + win.d_s <= last_col)
    rows = np.flatnonzero(keep)
    n_dropped = int(len(traj) - len(rows))
    # Neighbours of the kept rows: grid cells with an id, their track present and covering t - t_h .. t.
    grid = traj[rows, N_TRAJ_META:]
    r, cell = np.nonzero(grid > 0)
    nid = grid[r, cell].astype(np.int64)
    nj = tracks.find(ds[rows][r], nid)
    n_missing = int(np.sum(nj < 0))
    nok, ncol, noff = anchor(nj, frame[rows][r])
    usable = nok & (noff >= win.t_h)
    n_short = int(np.sum((nj >= 0) & ~usable))
    r, cell, ncol = r[usable], cell[usable], ncol[usable]
    ptr = np.searchsorted(r, np.arange(len(rows) + 1)).astype(np.int64)
    return SampleIndex(
        rows=rows,
        col=col[rows],
        last_col=last_col[rows],
        lat=lat[rows],
        lon=lon[rows],
        nbr_ptr=ptr,
        nbr_col=ncol.astype(np.int64),
        nbr_cell=cell.astype(np.int64),
        n_dropped_rows=n_dropped,
        n_missing_nbrs=n_missing,
        n_short_nbrs=n_short,
    )


class TrajectoryBatches(Dataset):
    """A split's samples; ``ds[ids]`` (an int array of sample ids) is one whole batch (a dict of tensors):

    ``hist (T_h', B, 2)``, ``nbrs (T_h', N, 2)``, ``nbr_batch (N,)``, ``nbr_cell (N,)``, ``fut (T_f', B, 2)``,
    ``fut_mask (T_f', B)``, ``lat (B,)``, ``lon (B,)``, ``idx (B,)`` (sample ids); positions relative to the
    target's current one, float32."""

    def __init__(self, split: SplitData, win: Windows, grid_cells: int, path: str = "") -> None:
        self.win = win
        self.index = build_index(split, win, grid_cells, path)
        self.traj = split.traj
        self.xy = np.ascontiguousarray(split.tracks.data[1:3].T)  # (total, 2) float64
        self._hoff = win.hist_offsets
        self._foff = win.fut_offsets

    def __len__(self) -> int:
        return len(self.index)

    def neighbours(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pair positions into nbr_col/nbr_cell, batch row of each) for samples ``ids``."""
        ptr = self.index.nbr_ptr
        lo, hi = ptr[ids], ptr[ids + 1]
        counts = hi - lo
        total = int(counts.sum())
        batch = np.repeat(np.arange(len(ids)), counts)
        pairs = np.repeat(lo - (np.cumsum(counts) - counts), counts) + np.arange(total)
        return pairs, batch

    def __getitem__(self, ids) -> dict[str, torch.Tensor]:
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        ix = self.index
        col = ix.col[ids]
        ref = self.xy[col]  # (B, 2)
        hist = self.xy[col[:, None] + self._hoff[None, :]] - ref[:, None, :]  # (B, T_h', 2)
        fcol = col[:, None] + self._foff[None, :]
        mask = fcol <= ix.last_col[ids][:, None]
        fut = self.xy[np.minimum(fcol, ix.last_col[ids][:, None])] - ref[:, None, :]
        fut[~mask] = 0.0
        pairs, nb = self.neighbours(ids)
        ncol = ix.nbr_col[pairs]
        nbrs = self.xy[ncol[:, None] + self._hoff[None, :]] - ref[nb][:, None, :]
        f32 = np.float32
        return {
            "hist": torch.from_numpy(np.ascontiguousarray(hist.transpose(1, 0, 2), dtype=f32)),
            "nbrs": torch.from_numpy(np.ascontiguousarray(nbrs.transpose(1, 0, 2), dtype=f32)),
            "nbr_batch": torch.from_numpy(nb.astype(np.int64)),
            "nbr_cell": torch.from_numpy(ix.nbr_cell[pairs]),
            "fut": torch.from_numpy(np.ascontiguousarray(fut.transpose(1, 0, 2), dtype=f32)),
            "fut_mask": torch.from_numpy(np.ascontiguousarray(mask.T, dtype=f32)),
            "lat": torch.from_numpy(ix.lat[ids]),
            "lon": torch.from_numpy(ix.lon[ids]),
            "idx": torch.from_numpy(ids),
        }

    def full_rate(self, ids: np.ndarray, t_h: int, t_f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Absolute 10 Hz windows of samples ``ids``: history ``(B, t_h + 1, 2)`` (frames t - t_h .. t),
        future ``(B, t_f, 2)`` (frames t + 1 .. t + t_f) and its validity mask ``(B, t_f)`` (float64)."""
        ix = self.index
        col = ix.col[ids]
        hist = self.xy[col[:, None] + np.arange(-t_h, 1)[None, :]]
        fcol = col[:, None] + np.arange(1, t_f + 1)[None, :]
        mask = fcol <= ix.last_col[ids][:, None]
        fut = self.xy[np.minimum(fcol, ix.last_col[ids][:, None])]
        return hist, fut, mask

    def normalisation(self, n: int = 20000, seed: int = 0) -> dict:
        """Per-axis RMS scales from up to ``n`` samples: inputs (target + neighbour histories) and
        outputs (future positions; with ``residual_cv`` their deviation from constant velocity)."""
        rng = np.random.default_rng(seed)
        ids = np.sort(rng.choice(len(self), size=min(n, len(self)), replace=False))
        b = self[ids]
        pos = torch.cat([b["hist"], b["nbrs"]], 1).double()
        x = pos.reshape(-1, 2)
        step = (pos[1:] - pos[:-1]).reshape(-1, 2)
        m = b["fut_mask"].double().unsqueeze(-1)
        fut = b["fut"].double()
        vel = (b["hist"][-1] - b["hist"][-2]).double()
        steps = torch.arange(1, fut.shape[0] + 1, dtype=torch.float64).view(-1, 1, 1)
        res = fut - steps * vel.unsqueeze(0)
        cnt = m.sum().clamp_min(1.0)

        def rms(v: torch.Tensor) -> list[float]:
            return [max(float(s), 1e-3) for s in torch.sqrt((v * v * m).sum((0, 1)) / cnt)]

        return {
            "input_scale": [max(float(s), 1e-3) for s in torch.sqrt((x * x).mean(0))],
            "velocity_scale": [max(float(s), 1e-3) for s in torch.sqrt((step * step).mean(0))],
            "output_scale": rms(fut),
            "output_scale_residual": rms(res),
            "n_samples": int(len(ids)),
        }


class BatchSampler(Sampler):
    """Yields whole batches (int arrays of sample ids): a fresh permutation per epoch from ``seed + epoch``
    (so a resumed epoch sees the same batches), sharded over DDP ranks (training: every rank the same
    count of batches; evaluation: every sample once)."""

    def __init__(
        self, n: int, batch_size: int, shuffle: bool, seed: int = 0, drop_last: bool = False
    ) -> None:
        self.n = n
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.seed = seed
        self.drop_last = drop_last
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    @staticmethod
    def _rank_world() -> tuple[int, int]:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            return torch.distributed.get_rank(), torch.distributed.get_world_size()
        return 0, 1

    def _n_batches(self) -> int:
        return self.n // self.batch_size if self.drop_last else -(-self.n // self.batch_size)

    def _shard(self, rank: int, world: int) -> tuple[int, int]:
        """Evaluation (no shuffle) under DDP: rank ``r`` takes the contiguous samples ``[lo, hi)``, so
        every sample is evaluated exactly once and every rank has some (the sums are reduced)."""
        if self.n < world:
            raise ValueError(
                f"{self.n} evaluation samples cannot be shared by {world} DDP ranks: use fewer devices"
            )
        return rank * self.n // world, (rank + 1) * self.n // world

    def __len__(self) -> int:
        rank, world = self._rank_world()
        if world > 1 and not self.shuffle:
            lo, hi = self._shard(rank, world)
            return -(-(hi - lo) // self.batch_size)
        return self._n_batches() // world if world > 1 else self._n_batches()

    def __iter__(self) -> Iterator[np.ndarray]:
        rank, world = self._rank_world()
        if world > 1 and not self.shuffle:
            lo, hi = self._shard(rank, world)
            for k in range(lo, hi, self.batch_size):
                yield np.arange(k, min(k + self.batch_size, hi))
            return
        # Training: every rank the same number of whole batches of one shared permutation.
        order = (
            np.random.default_rng(self.seed + self.epoch).permutation(self.n)
            if self.shuffle
            else np.arange(self.n)
        )
        nb = self._n_batches()
        mine = range(rank, (nb // world) * world, world) if world > 1 else range(nb)
        for k in mine:
            yield order[k * self.batch_size : (k + 1) * self.batch_size]


def _loader(ds: TrajectoryBatches, sampler: BatchSampler, workers: int) -> DataLoader:
    return DataLoader(
        ds,
        sampler=sampler,
        batch_size=None,
        num_workers=workers,
        persistent_workers=workers > 0,
        pin_memory=False,
    )


# ---------------------------------------------------------------------------------------- checks
def check_meta(root: str, cfg) -> dict | None:
    """The dataset's meta.json (None for the NGSIM files, which have none) checked against the data
    config: units, frame rate and grid; one-line ``DatasetError`` naming the file and the mismatch."""
    meta = load_meta(root)
    if meta is None:
        return None
    where = f"'{Path(root) / 'meta.json'}'"
    units = (meta.get("units") or {}).get("length")
    if units != cfg.units:
        raise DatasetError(f"{where}: dataset length units '{units}', data config expects '{cfg.units}'")
    rate = meta.get("frame_rate_hz")
    if rate is None or abs(float(rate) - float(cfg.frame_rate_hz)) > 1e-6:
        raise DatasetError(
            f"{where}: dataset frame rate {rate} Hz, data config expects {cfg.frame_rate_hz} Hz"
        )
    g = meta.get("grid") or {}
    want = {k: cfg.grid[k] for k in ("cells", "cell_length", "lanes", "left_step")}
    got = {k: g.get(k) for k in want}
    if any(got[k] is None or abs(float(got[k]) - float(want[k])) > 1e-9 for k in want):
        raise DatasetError(f"{where}: dataset grid {got} does not match the config's grid {want}")
    return meta


def length_to_m(units: str) -> float:
    """Metres per dataset length unit; one-line ``DatasetError`` for an unknown unit."""
    if units not in UNIT_TO_M:
        raise DatasetError(f"data.units '{units}' unknown: use one of {sorted(UNIT_TO_M)}")
    return UNIT_TO_M[units]


def windows_from_cfg(cfg) -> Windows:
    try:
        return Windows(int(cfg.t_h), int(cfg.t_f), int(cfg.d_s))
    except ValueError as exc:
        raise DatasetError(f"data config: {exc}") from None


def load_batches(cfg, split: str) -> TrajectoryBatches:
    """Load one split of ``cfg.root`` (data config) as batches; one-line ``DatasetError`` on bad input."""
    root = str(cfg.root)
    fmt = cfg.get("format") or detect_format(root)
    path = split_path(root, split, fmt)
    data = load_split(root, split, fmt)
    ds = TrajectoryBatches(data, windows_from_cfg(cfg), int(cfg.grid.cells), str(path))
    ix = ds.index
    if len(ds) == 0:
        raise DatasetError(
            f"'{path}': no usable samples ({len(data.traj)} rows, none with {cfg.t_h} frames of history)"
        )
    log.info(
        "%s: %d samples (%d rows skipped), %.2f neighbours/sample "
        "(%d named but without track, %d without full history)",
        path,
        len(ds),
        ix.n_dropped_rows,
        len(ix.nbr_col) / len(ds),
        ix.n_missing_nbrs,
        ix.n_short_nbrs,
    )
    return ds


class CSLSTMDataModule(L.LightningDataModule):
    """Train/val/test batches of one dataset (conf/data/*.yaml)."""

    def __init__(self, cfg, seed: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.seed = int(seed)
        self.length_to_m = length_to_m(str(cfg.units))
        self.meta = None
        self.splits: dict[str, TrajectoryBatches] = {}

    def prepare(self, *splits: str) -> None:
        """Check meta.json and load the given splits (idempotent); call before building the model."""
        if self.meta is None:
            self.meta = check_meta(str(self.cfg.root), self.cfg)
        for s in splits:
            if s not in self.splits:
                self.splits[s] = load_batches(self.cfg, s)

    def model_inputs(self, residual_cv: bool = True) -> dict:
        """The :class:`cslstm.model.CSLSTM` arguments the data fixes: grid, history/future lengths,
        ``sigma_min`` and the train split's normalisation (output scale: of the deviation from constant
        velocity with ``residual_cv``, of the whole displacement without)."""
        self.prepare("train")
        win = windows_from_cfg(self.cfg)
        norm = self.splits["train"].normalisation(seed=self.seed)
        return {
            "cells": int(self.cfg.grid.cells),
            "lanes": int(self.cfg.grid.lanes),
            "hist_len": win.hist_len,
            "fut_len": win.fut_len,
            "d_s": win.d_s,
            "sigma_min": float(self.cfg.sigma_min),
            "input_scale": list(norm["input_scale"]),
            "velocity_scale": list(norm["velocity_scale"]),
            "output_scale": list(norm["output_scale_residual" if residual_cv else "output_scale"]),
        }

    def setup(self, stage: str | None = None) -> None:
        self.prepare(
            *(
                {"fit": ("train", "val"), "validate": ("val",), "test": ("test",)}.get(
                    stage or "fit", ("train", "val")
                )
            )
        )

    def train_dataloader(self) -> DataLoader:
        ds = self.splits["train"]
        s = BatchSampler(len(ds), int(self.cfg.batch_size), shuffle=True, seed=self.seed, drop_last=True)
        return _loader(ds, s, int(self.cfg.num_workers))

    def _eval_loader(self, split: str) -> DataLoader:
        ds = self.splits[split]
        return _loader(
            ds, BatchSampler(len(ds), int(self.cfg.eval_batch_size), shuffle=False), int(self.cfg.num_workers)
        )

    def val_dataloader(self) -> DataLoader:
        return self._eval_loader("val")

    def test_dataloader(self) -> DataLoader:
        return self._eval_loader("test")
