"""Samples of the NGSIM-style tables as whole, vectorised batches (``conf/data/*.yaml``).

Everything per-sample is prepared once, with array operations, when a split is loaded
(:func:`build_index`): the data column of every target's anchor frame (``Tracks.find`` + frame offset),
the end of its track, and a CSR list of its usable neighbours (their anchor column and grid cell).
A batch is then pure fancy indexing into one ``(total, 2)`` array of positions
(:meth:`TrajectoryBatches.__getitem__` takes a whole array of sample ids), and the sampler yields whole
batches, so the DataLoader's collate has nothing to do.

Samples follow the reference (Deo & Trivedi's ``ngsimDataset``): history = ``t_h / d_s + 1`` points
(:func:`cslstm.model.history_offsets`: frames ``t - t_h .. t`` every ``d_s``, or with ``last_step = 1`` the
last point 0.1 s before ``t`` and every ``d_s`` before that), future = frames ``t + d_s .. t + t_f`` every
``d_s`` (cut at the track's end; a mask marks the valid points), both relative to the target's position
at ``t``. Rows whose target lacks ``t_h`` frames of history or ``d_s`` frames of future are skipped.

Partial histories (project's choice, docs/training.md): a neighbour is used when its track covers
``t - min_history .. t`` (``min_history = t_h``: the reference), its points before its first frame NaN
(the model pads them); in the training split a seeded share ``partial_share`` of the samples also has its
target's history cut to ``U{min_history .. t_h - 1}`` frames.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import lightning.pytorch as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from cslstm.model import history_offsets
from datagen.dataset import (
    N_TRAJ_META,
    UNIT_TO_M,
    DatasetError,
    SplitData,
    Tracks,
    check_split_digest,
    detect_format,
    load_meta,
    load_split,
    split_path,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Windows:
    """Sample geometry in frames: ``last_step`` 0 means ``d_s`` (the reference's layout), ``min_history`` 0
    means ``t_h`` (full histories only, the reference)."""

    t_h: int = 30
    t_f: int = 50
    d_s: int = 2
    last_step: int = 0
    min_history: int = 0

    def __post_init__(self) -> None:
        if self.d_s < 1 or self.t_h < self.d_s or self.t_f < self.d_s:
            raise ValueError(
                f"need d_s >= 1 and t_h, t_f >= d_s, got t_h={self.t_h} t_f={self.t_f} d_s={self.d_s}"
            )
        if self.t_h % self.d_s or self.t_f % self.d_s:
            raise ValueError(f"t_h={self.t_h} and t_f={self.t_f} must be multiples of d_s={self.d_s}")
        object.__setattr__(self, "last_step", int(self.last_step) or self.d_s)
        object.__setattr__(self, "min_history", int(self.min_history) or self.t_h)
        if not 1 <= self.last_step <= self.d_s:
            raise ValueError(f"last_step={self.last_step} must be 1 .. d_s={self.d_s} frames")
        if not self.last_step <= self.min_history <= self.t_h:
            raise ValueError(
                f"min_history={self.min_history} must be last_step={self.last_step} .. t_h={self.t_h} frames "
                "(the last two history points are always observed)"
            )

    @classmethod
    def from_sidecar(cls, side: dict) -> Windows:
        """The history layout an export's sidecar names (an older sidecar without ``last_step`` /
        ``min_history``: the reference's layout, full histories only)."""
        return cls(
            int(side["t_h"]),
            int(side["t_f"]),
            int(side["d_s"]),
            int(side.get("last_step", side["d_s"])),
            int(side.get("min_history", side["t_h"])),
        )

    @property
    def hist_len(self) -> int:
        return self.t_h // self.d_s + 1

    @property
    def fut_len(self) -> int:
        return self.t_f // self.d_s

    @property
    def hist_offsets(self) -> np.ndarray:
        return np.array(history_offsets(self.t_h, self.d_s, self.last_step), dtype=np.int64)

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
    hist_frames: np.ndarray  # (S,) frames of the target's history before the anchor that are observed
    nbr_ptr: np.ndarray  # (S + 1,) CSR pointers into nbr_col / nbr_cell
    nbr_col: np.ndarray  # (P,) data column of the neighbour at the anchor frame
    nbr_cell: np.ndarray  # (P,) flat grid index
    nbr_frames: np.ndarray  # (P,) frames of the neighbour's history before the anchor (at most t_h)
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
    # Neighbours of the kept rows: grid cells with an id, their track present and covering
    # t - min_history .. t.
    grid = traj[rows, N_TRAJ_META:]
    r, cell = np.nonzero(grid > 0)
    nid = grid[r, cell].astype(np.int64)
    nj = tracks.find(ds[rows][r], nid)
    n_missing = int(np.sum(nj < 0))
    nok, ncol, noff = anchor(nj, frame[rows][r])
    usable = nok & (noff >= win.min_history)
    n_short = int(np.sum((nj >= 0) & ~usable))
    r, cell, ncol, noff = r[usable], cell[usable], ncol[usable], noff[usable]
    ptr = np.searchsorted(r, np.arange(len(rows) + 1)).astype(np.int64)
    return SampleIndex(
        rows=rows,
        col=col[rows],
        last_col=last_col[rows],
        lat=lat[rows],
        lon=lon[rows],
        hist_frames=np.minimum(off[rows], win.t_h).astype(np.int64),
        nbr_ptr=ptr,
        nbr_col=ncol.astype(np.int64),
        nbr_cell=cell.astype(np.int64),
        nbr_frames=np.minimum(noff, win.t_h).astype(np.int64),
        n_dropped_rows=n_dropped,
        n_missing_nbrs=n_missing,
        n_short_nbrs=n_short,
    )


def partial_history_frames(full: np.ndarray, win: Windows, share: float, seed: int) -> np.ndarray:
    """Observed history frames per sample after cutting a seeded ``share`` of them to
    ``U{min_history .. t_h - 1}`` frames (``full``: the frames each sample has)."""
    out = np.array(full, dtype=np.int64)
    if share <= 0 or win.min_history >= win.t_h or len(out) == 0:
        return out
    rng = np.random.default_rng(seed)
    cut = rng.random(len(out)) < share
    frames = rng.integers(win.min_history, win.t_h, size=len(out))
    out[cut] = np.minimum(out[cut], frames[cut])
    return out


class TrajectoryBatches(Dataset):
    """A split's samples; ``ds[ids]`` (an int array of sample ids) is one whole batch (a dict of tensors):

    ``hist (T_h', B, 2)``, ``nbrs (T_h', N, 2)``, ``nbr_batch (N,)``, ``nbr_cell (N,)``, ``fut (T_f', B, 2)``,
    ``fut_mask (T_f', B)``, ``lat (B,)``, ``lon (B,)``, ``idx (B,)`` (sample ids); positions relative to the
    target's current one, float32, NaN at history points before a track's first frame (partial histories,
    see the module docstring). ``partial_share`` / ``seed``: the share of samples whose target history is
    cut (:func:`partial_history_frames`; 0 for the validation and test splits)."""

    def __init__(
        self,
        split: SplitData,
        win: Windows,
        grid_cells: int,
        path: str = "",
        partial_share: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.win = win
        self.index = build_index(split, win, grid_cells, path)
        self.index.hist_frames = partial_history_frames(self.index.hist_frames, win, partial_share, seed)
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
        hist = self.history(col, ix.hist_frames[ids]) - ref[:, None, :]  # (B, T_h', 2)
        fcol = col[:, None] + self._foff[None, :]
        mask = fcol <= ix.last_col[ids][:, None]
        fut = self.xy[np.minimum(fcol, ix.last_col[ids][:, None])] - ref[:, None, :]
        fut[~mask] = 0.0
        pairs, nb = self.neighbours(ids)
        nbrs = self.history(ix.nbr_col[pairs], ix.nbr_frames[pairs]) - ref[nb][:, None, :]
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

    def history(self, col: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Absolute history points ``(n, T_h', 2)`` of the tracks at data columns ``col``, NaN at the points
        more than ``frames`` frames back (before the track's first frame, or cut)."""
        off = self._hoff[None, :]
        seen = -off <= frames[:, None]
        out = self.xy[col[:, None] + np.where(seen, off, 0)]
        out[~seen] = np.nan
        return out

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
        x = x[torch.isfinite(x).all(1)]
        d = pos[1:] - pos[:-1]
        d[-1] *= self.win.d_s / self.win.last_step  # as the model scales the last displacement
        step = d.reshape(-1, 2)
        step = step[torch.isfinite(step).all(1)]
        m = b["fut_mask"].double().unsqueeze(-1)
        fut = b["fut"].double()
        vel = (b["hist"][-1] - b["hist"][-2]).double() * (self.win.d_s / self.win.last_step)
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
    """The dataset's meta.json checked against the data config: units, frame rate and grid; one-line
    ``DatasetError`` naming the file and the mismatch. Without one: refused, unless the data config says
    ``require_meta: false`` (the reference NGSIM preprocessing's files, which have none; None)."""
    meta = load_meta(root)
    if meta is None:
        detect_format(root)  # a folder without any dataset file says so first
        if bool(cfg.get("require_meta", True)):
            raise DatasetError(
                f"no meta.json in '{root}': not a dataset the recorder or converter wrote (its units, grid and "
                "file digests unknown); write it with datagen/record.py or datagen/convert.py, or set "
                "data.require_meta=false for the reference NGSIM preprocessing's files"
            )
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


def check_loader_sizes(cfg) -> None:
    """``batch_size`` and ``eval_batch_size`` whole numbers >= 1, ``num_workers`` >= 0 (data config);
    one-line ``DatasetError`` otherwise."""
    for key, low, example in (("batch_size", 1, 128), ("eval_batch_size", 1, 512), ("num_workers", 0, 0)):
        v = cfg.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            raise DatasetError(f"data.{key} must be a whole number >= {low}, got {v}: e.g. data.{key}={example}")


def length_to_m(units: str) -> float:
    """Metres per dataset length unit; one-line ``DatasetError`` for an unknown unit."""
    if units not in UNIT_TO_M:
        raise DatasetError(f"data.units '{units}' unknown: use one of {sorted(UNIT_TO_M)}")
    return UNIT_TO_M[units]


def windows_from_cfg(cfg) -> Windows:
    try:
        return Windows(int(cfg.t_h), int(cfg.t_f), int(cfg.d_s), int(cfg.last_step), int(cfg.min_history))
    except ValueError as exc:
        raise DatasetError(f"data config: {exc}") from None


def data_roots(cfg) -> list[str]:
    """``data.root``: one dataset folder, or a list of them whose splits are used together (e.g. the
    recording and a closed-loop export, docs/training.md, Training data from the closed loop)."""
    root = cfg.root
    roots = [str(root)] if isinstance(root, str | Path) else [str(r) for r in root]
    if not roots:
        raise DatasetError("data.root is an empty list: give a dataset folder or a list of them")
    if len(set(roots)) != len(roots):
        raise DatasetError(f"data.root lists a folder twice: {roots}")
    return roots


def merge_splits(parts: list[SplitData]) -> SplitData:
    """One split of several datasets: each part's dsIds renumbered after the previous parts' largest."""
    if len(parts) == 1:
        return parts[0]
    trajs, keys, starts, lengths, datas = [], [], [], [], []
    ds_off, col_off = 0, 0
    for p in parts:
        traj = p.traj.copy()
        traj[:, 0] += ds_off
        k = p.tracks.keys.copy()
        k[:, 0] += ds_off
        trajs.append(traj)
        keys.append(k)
        starts.append(p.tracks.start + col_off)
        lengths.append(p.tracks.length)
        datas.append(p.tracks.data)
        ds_off += int(max(p.traj[:, 0].max(initial=0), p.tracks.keys[:, 0].max(initial=0)))
        col_off += p.tracks.data.shape[1]
    if len({t.shape[1] for t in trajs}) != 1:
        raise DatasetError(
            f"data.root: the datasets have different grids ({[t.shape[1] for t in trajs]} columns)"
        )
    tracks = Tracks(np.concatenate(keys), np.concatenate(starts), np.concatenate(lengths), np.hstack(datas))
    return SplitData(np.vstack(trajs), tracks)


def load_union(cfg, split: str) -> tuple[SplitData, str]:
    """One split of every folder of ``data.root`` (:func:`data_roots`) together, and the files' names."""
    parts, paths = [], []
    for root in data_roots(cfg):
        fmt = cfg.get("format") or detect_format(root)
        paths.append(str(split_path(root, split, fmt)))
        meta = load_meta(root)
        if meta is not None and split_path(root, split, fmt).exists():
            check_split_digest(root, split, fmt, meta)
        parts.append(load_split(root, split, fmt))
    return merge_splits(parts), " + ".join(paths)


def export_samples(cfg, side: dict, split: str, purpose: str = "") -> tuple[TrajectoryBatches, Windows]:
    """The samples of ``split`` of every folder of ``cfg.root`` (``data``) cut to the history layout an
    export's sidecar names (:meth:`Windows.from_sidecar`), and that layout; a split without a usable
    sample is a :class:`DatasetError` (``purpose`` ends its message, e.g. " to calibrate on")."""
    win = Windows.from_sidecar(side)
    data, path = load_union(cfg, split)
    ds = TrajectoryBatches(data, win, int(cfg.grid.cells), path)
    if len(ds) == 0:
        raise DatasetError(f"'{path}': no usable samples{purpose}")
    return ds, win


def check_metas(cfg) -> dict | None:
    """:func:`check_meta` of every folder of ``data.root``: its meta.json (one folder), None (NGSIM files),
    or for several the combined ``digest`` (of their digests in order) with each folder's."""
    roots = data_roots(cfg)
    metas = [check_meta(r, cfg) for r in roots]
    if len(roots) == 1:
        return metas[0]
    digests = [(m or {}).get("digest") for m in metas]
    combined = hashlib.sha256("".join(d or "-" for d in digests).encode()).hexdigest()
    return {
        "digest": combined,
        "format": (metas[0] or {}).get("format"),
        "parts": [{"root": r, "digest": d} for r, d in zip(roots, digests, strict=True)],
    }


def load_batches(cfg, split: str, seed: int = 0) -> TrajectoryBatches:
    """Load one split of ``cfg.root`` (data config; a folder or a list of them) as batches, the training
    split with ``cfg.partial_share`` of its samples' histories cut; one-line ``DatasetError`` on bad input."""
    data, path = load_union(cfg, split)
    share = float(cfg.partial_share) if split == "train" else 0.0
    ds = TrajectoryBatches(data, windows_from_cfg(cfg), int(cfg.grid.cells), path, share, seed)
    ix = ds.index
    if len(ds) == 0:
        raise DatasetError(
            f"'{path}': no usable samples ({len(data.traj)} rows, none with {cfg.t_h} frames of history)"
        )
    log.info(
        "%s: %d samples (%d rows skipped), %.2f neighbours/sample "
        "(%d named but without track, %d with less than min_history frames)",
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
        check_loader_sizes(cfg)
        self.cfg = cfg
        self.seed = int(seed)
        self.length_to_m = length_to_m(str(cfg.units))
        self.meta = None
        self.splits: dict[str, TrajectoryBatches] = {}

    def prepare(self, *splits: str) -> None:
        """Check meta.json and load the given splits (idempotent); call before building the model."""
        if self.meta is None:
            self.meta = check_metas(self.cfg)
        for s in splits:
            if s not in self.splits:
                self.splits[s] = load_batches(self.cfg, s, self.seed)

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
            "last_step": win.last_step,
            "sigma_min": float(self.cfg.sigma_min),
            "input_scale": list(norm["input_scale"]),
            "velocity_scale": list(norm["velocity_scale"]),
            "output_scale": list(norm["output_scale_residual" if residual_cv else "output_scale"]),
        }

    def class_counts(self) -> dict[str, list[int]]:
        """The training split's samples per maneuver class: ``{"lat": [keep, left, right], "lon": [normal,
        braking]}`` (what ``*_class_weights: balanced`` of the LightningModule weighs by)."""
        self.prepare("train")
        ix = self.splits["train"].index
        return {
            "lat": np.bincount(ix.lat, minlength=3).tolist(),
            "lon": np.bincount(ix.lon, minlength=2).tolist(),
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
