"""NGSIM-style dataset tables (the layout of Deo & Trivedi's CS-LSTM preprocessing) and their files.

``traj``: one row per (vehicle, anchor frame), float64 columns
``[dsId, vehId, frame, localX, localY, laneId, lat, lon, grid_0 .. grid_{3G-1}]`` with localX the
lateral and localY the longitudinal position (NGSIM's naming), lat/lon the maneuver classes
(:mod:`datagen.labels`) and the grid the neighbour ids (:mod:`datagen.grid`).

``tracks[dsId][vehId]``: ``[frame; localX; localY]`` (3 x n) over the vehicle's recorded life. Held
flat in :class:`Tracks` (all tracks concatenated, with an index), which is also the fast on-disk
layout (``format=npz``: ``TrainSet.npz`` ...); ``format=mat`` writes the reference layout
(``TrainSet.mat`` with ``traj`` and the cell array ``tracks`` of shape (n_datasets, max_vehId)).
Both files are written byte-deterministically.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TRAJ_COLUMNS = ("dsId", "vehId", "frame", "localX", "localY", "laneId", "lat", "lon")
N_TRAJ_META = len(TRAJ_COLUMNS)
SPLITS = {"train": "TrainSet", "val": "ValSet", "test": "TestSet"}
FORMATS = ("npz", "mat")
META_FILE = "meta.json"
UNIT_TO_M = {"m": 1.0, "ft": 0.3048}
"""Length units the pipeline knows (SUMO recordings: m; the NGSIM preprocessing: ft), metres per unit."""
MAX_ID = 2**31 - 1
"""Largest dsId / vehId / frame / neighbour id the index accepts (ids are packed into int64 keys, two
per key, by :meth:`Tracks.find`)."""
_ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)
_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by datagen (lanechange-mpc)"


class DatasetError(ValueError):
    """A dataset file is missing, corrupt or does not match what was asked for (one-line message)."""


@dataclass
class Tracks:
    """All tracks of a split, concatenated: track ``i`` is ``data[:, start[i]:start[i] + length[i]]``."""

    keys: np.ndarray  # (M, 2) int64 (dsId, vehId), sorted lexicographically
    start: np.ndarray  # (M,) int64
    length: np.ndarray  # (M,) int64
    data: np.ndarray  # (3, total) float64 rows frame, localX, localY

    @classmethod
    def from_dict(cls, tracks: dict[tuple[int, int], np.ndarray]) -> Tracks:
        keys = sorted(tracks)
        arrays = [np.asarray(tracks[k], dtype=np.float64).reshape(3, -1) for k in keys]
        length = np.array([a.shape[1] for a in arrays], dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64)
        data = np.concatenate(arrays, axis=1) if arrays else np.zeros((3, 0))
        return cls(np.array(keys, dtype=np.int64).reshape(-1, 2), start, length, data)

    def __len__(self) -> int:
        return len(self.keys)

    def find(self, ds: np.ndarray, veh: np.ndarray) -> np.ndarray:
        """Row of each (ds, veh) pair in ``keys``, -1 where there is no such track (vectorised)."""
        ds = np.asarray(ds, dtype=np.int64)
        veh = np.asarray(veh, dtype=np.int64)
        if len(self.keys) == 0:
            return np.full(ds.shape, -1, dtype=np.int64)
        code = self.keys[:, 0] * (1 << 32) + self.keys[:, 1]
        q = ds * (1 << 32) + veh
        i = np.clip(np.searchsorted(code, q), 0, len(code) - 1)
        return np.where(code[i] == q, i, -1)

    def get(self, ds: int, veh: int) -> np.ndarray | None:
        i = int(self.find(np.array([ds]), np.array([veh]))[0])
        if i < 0:
            return None
        return self.data[:, self.start[i] : self.start[i] + self.length[i]]

    def to_cell(self) -> np.ndarray:
        """The reference layout: object array (n_datasets, max_vehId) of 3 x n arrays (empty if none)."""
        n_ds = int(self.keys[:, 0].max()) if len(self) else 0
        n_veh = int(self.keys[:, 1].max()) if len(self) else 0
        cell = np.empty((n_ds, n_veh), dtype=object)
        for i in range(n_ds):
            for j in range(n_veh):
                cell[i, j] = np.zeros((0, 0))
        for (ds, veh), s, n in zip(self.keys, self.start, self.length, strict=True):
            cell[ds - 1, veh - 1] = self.data[:, s : s + n]
        return cell

    @classmethod
    def from_cell(cls, cell: np.ndarray) -> Tracks:
        tracks = {}
        cell = np.atleast_2d(cell)
        for i in range(cell.shape[0]):
            for j in range(cell.shape[1]):
                a = np.asarray(cell[i, j], dtype=np.float64)
                if a.size:
                    tracks[(i + 1, j + 1)] = a.reshape(3, -1)
        return cls.from_dict(tracks)


@dataclass
class SplitData:
    """One split (train, val or test): its anchor rows and every track they need."""

    traj: np.ndarray
    tracks: Tracks

    @property
    def grid_size(self) -> int:
        return self.traj.shape[1] - N_TRAJ_META


def split_path(root: str | os.PathLike, split: str, fmt: str) -> Path:
    if split not in SPLITS:
        raise DatasetError(f"unknown split '{split}': use one of {sorted(SPLITS)}")
    return Path(root) / f"{SPLITS[split]}.{fmt}"


# ---------------------------------------------------------------------------------------- writing
_MI_INT8, _MI_INT32, _MI_UINT32, _MI_DOUBLE, _MI_MATRIX = 1, 5, 6, 9, 14
"""MAT-file v5 data types (the MAT-File Format reference, table 1-1)."""
_MX_DOUBLE_CLASS = 6
"""MAT-file v5 array class of a double matrix."""
_MAT_HEADER_BYTES = 128
"""The MAT-file v5 header: 116 bytes of text, 8 of subsystem offset, the version and the endian mark."""


def _npz_member(zf: zipfile.ZipFile, name: str, arr) -> None:
    """One ``.npy`` member written piece by piece (an ndarray or a :class:`datagen.spool.TrajSpool`),
    byte for byte what ``np.save`` writes into ``zf.writestr``."""
    from datagen.spool import TrajSpool

    head = io.BytesIO()
    if isinstance(arr, TrajSpool):
        header = {"descr": np.dtype(np.float64).str, "fortran_order": False, "shape": arr.shape}
        pieces = arr.row_major()
    else:
        arr = np.ascontiguousarray(arr)
        header = np.lib.format.header_data_from_array_1_0(arr)
        flat = arr.reshape(-1)
        step = max(1, (64 << 20) // max(arr.itemsize, 1))
        pieces = (flat[i : i + step] for i in range(0, len(flat), step))
    np.lib.format.write_array_header_1_0(head, header)
    info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_EPOCH)
    info.external_attr = 0o644 << 16
    info.file_size = len(head.getvalue()) + int(np.prod(header["shape"])) * np.dtype(header["descr"]).itemsize
    with zf.open(info, "w") as dest:
        dest.write(head.getvalue())
        for piece in pieces:
            dest.write(memoryview(np.ascontiguousarray(piece)).cast("B"))


def _write_npz(path: Path, arrays: dict) -> None:
    """An uncompressed .npz (``np.load`` reads it) with fixed timestamps, so it is byte-deterministic;
    written piece by piece, so a table on disk (:class:`datagen.spool.TrajSpool`) is never whole in memory."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            _npz_member(zf, name, arr)


def _mat_double_matrix(f, name: str, shape: tuple[int, int], pieces) -> None:
    """A MAT-file v5 double matrix element (``scipy.io.savemat``'s bytes) from its column-major data
    ``pieces``; the name at most 4 characters (written in the tag, as scipy does)."""
    data_bytes = shape[0] * shape[1] * 8
    if len(name) > 4 or data_bytes >= 1 << 32:
        raise DatasetError(f"cannot write '{name}' of shape {shape} as a MAT-file v5 matrix (at most 4 GB)")
    body = np.array([_MI_UINT32, 8, _MX_DOUBLE_CLASS, 0, _MI_INT32, 8], dtype="<u4").tobytes()
    body += np.array(shape, dtype="<i4").tobytes()
    body += np.array([(len(name) << 16) | _MI_INT8], dtype="<u4").tobytes() + name.encode().ljust(4, b"\0")
    body += np.array([_MI_DOUBLE, data_bytes], dtype="<u4").tobytes()
    f.write(np.array([_MI_MATRIX, len(body) + data_bytes], dtype="<u4").tobytes() + body)
    for piece in pieces:
        f.write(piece)


def _write_mat(path: Path, split: SplitData) -> None:
    from scipy.io import savemat

    from datagen.spool import TrajSpool

    if isinstance(split.traj, TrajSpool):
        # scipy writes the tracks; the traj matrix, streamed from disk, goes before them as savemat puts it
        buf = io.BytesIO()
        savemat(buf, {"tracks": split.tracks.to_cell()}, do_compression=False)
        tracks = buf.getbuffer()
        with open(path, "wb") as f:
            f.write(_MAT_HEADER.ljust(116, b" ") + tracks[116:_MAT_HEADER_BYTES])
            _mat_double_matrix(f, "traj", split.traj.shape, split.traj.column_major())
            f.write(tracks[_MAT_HEADER_BYTES:])
        return
    savemat(path, {"traj": split.traj, "tracks": split.tracks.to_cell()}, do_compression=False)
    # scipy stamps the creation time into the 116-byte header text; fix it for determinism.
    with open(path, "r+b") as f:
        f.write(_MAT_HEADER.ljust(116, b" "))


def write_split(path: Path, split: SplitData, fmt: str) -> None:
    if fmt == "npz":
        t = split.tracks
        _write_npz(
            path,
            {
                "traj": split.traj,
                "tracks_keys": t.keys,
                "tracks_start": t.start,
                "tracks_length": t.length,
                "tracks_data": t.data,
            },
        )
    elif fmt == "mat":
        _write_mat(path, split)
    else:
        raise DatasetError(f"unknown format '{fmt}': use one of {list(FORMATS)}")


def meta_bytes(meta: dict) -> bytes:
    return (json.dumps(meta, indent=2, sort_keys=True) + "\n").encode()


# ---------------------------------------------------------------------------------------- reading
def detect_format(root: str | os.PathLike) -> str:
    for fmt in FORMATS:
        if split_path(root, "train", fmt).exists():
            return fmt
    raise DatasetError(
        f"no dataset in '{root}': expected TrainSet.npz or TrainSet.mat (run datagen/record.py)"
    )


def load_split(root: str | os.PathLike, split: str, fmt: str | None = None) -> SplitData:
    """Read one split written by the recorder (either format) or by the reference NGSIM preprocessing."""
    fmt = fmt or detect_format(root)
    path = split_path(root, split, fmt)
    if not path.exists():
        raise DatasetError(f"missing dataset file '{path}' (run datagen/record.py or point data.root at it)")
    try:
        if fmt == "npz":
            with np.load(path, allow_pickle=False) as z:
                traj = z["traj"]
                tracks = Tracks(z["tracks_keys"], z["tracks_start"], z["tracks_length"], z["tracks_data"])
        else:
            from scipy.io import loadmat

            m = loadmat(path)
            traj = np.asarray(m["traj"], dtype=np.float64)
            tracks = Tracks.from_cell(m["tracks"])
    except DatasetError:
        raise
    except Exception as exc:  # corrupt zip / mat / missing key
        raise DatasetError(f"corrupt dataset file '{path}': {type(exc).__name__}: {exc}") from None
    if traj.ndim != 2 or traj.shape[1] <= N_TRAJ_META:
        raise DatasetError(
            f"corrupt dataset file '{path}': traj has shape {traj.shape}, expected (N, 8 + grid)"
        )
    split = SplitData(np.asarray(traj, dtype=np.float64), tracks)
    validate_split(split, path)
    return split


def _first_bad(bad: np.ndarray) -> int | None:
    """Index of the first True of a flat boolean array, None if there is none."""
    i = int(np.argmax(bad)) if bad.size else 0
    return i if bad.size and bad[i] else None


def _whole_ids(values: np.ndarray, what: str, where: str) -> None:
    """``values (n, k)``: finite whole numbers in ``0 .. MAX_ID``; else a one-line DatasetError naming the
    row and the column."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return
    lo, hi = v.min(), v.max()  # NaN makes both NaN, which fails the comparisons
    if lo >= 0 and hi <= MAX_ID and not np.any(np.modf(v)[0]):
        return
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(v) | (v < 0) | (v > MAX_ID) | (v != np.floor(v))
    i = _first_bad(bad.reshape(-1))
    if i is not None:
        row, col = divmod(i, v.shape[1]) if v.ndim == 2 else (i, 0)
        raise DatasetError(
            f"corrupt dataset file '{where}': {what(col) if callable(what) else what} of row {row} is "
            f"{float(v.reshape(-1)[i]):g}, expected a whole number 0 .. {MAX_ID}"
        )


def validate_split(split: SplitData, where: str | os.PathLike) -> None:
    """Check a split's index and grid on load (vectorised): the traj ids, frames and grid ids whole
    numbers in range (a grid cell is 0 or a vehicle id), positions finite, and the tracks' index (keys
    unique whole ids in sorted order, every track a non-empty range inside ``tracks_data``, its frames
    finite). A one-line :class:`DatasetError` names the file and the row."""
    traj, t = split.traj, split.tracks
    where = str(where)
    _whole_ids(traj[:, 0:3], lambda c: TRAJ_COLUMNS[c], where)
    if not np.all(np.isfinite(traj[:, 3:N_TRAJ_META])):
        row = _first_bad(~np.isfinite(traj[:, 3:N_TRAJ_META]).all(axis=1))
        raise DatasetError(f"corrupt dataset file '{where}': non-finite position or label in traj row {row}")
    _whole_ids(traj[:, N_TRAJ_META:], lambda c: f"traj grid column {c}", where)
    keys, start, length, data = (np.asarray(a) for a in (t.keys, t.start, t.length, t.data))
    if keys.ndim != 2 or keys.shape[1] != 2 or start.shape != (len(keys),) or length.shape != (len(keys),):
        raise DatasetError(
            f"corrupt dataset file '{where}': tracks index of shapes keys {keys.shape}, start {start.shape}, "
            f"length {length.shape}; expected (M, 2), (M,), (M,)"
        )
    if data.ndim != 2 or data.shape[0] != 3:
        raise DatasetError(f"corrupt dataset file '{where}': tracks_data has shape {data.shape}, expected (3, n)")
    _whole_ids(keys, lambda c: ("tracks_keys dsId", "tracks_keys vehId")[c], where)
    _whole_ids(start.reshape(-1, 1), "tracks_start", where)
    total = data.shape[1]
    lf = length.astype(np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(lf) | (lf < 1) | (lf != np.floor(lf)) | (start.astype(np.float64) + lf > total)
    i = _first_bad(bad)
    if i is not None:
        raise DatasetError(
            f"corrupt dataset file '{where}': track row {i} (tracks_keys {keys[i].tolist()}) has "
            f"tracks_start {start[i].item()!r}, tracks_length {length[i].item()!r}: not a non-empty range inside "
            f"tracks_data's {total} columns"
        )
    code = keys[:, 0].astype(np.int64) * (1 << 32) + keys[:, 1].astype(np.int64)
    i = _first_bad(np.diff(code) <= 0)
    if i is not None:
        what = "twice" if code[i + 1] == code[i] else "out of order (keys must be sorted)"
        raise DatasetError(
            f"corrupt dataset file '{where}': tracks_keys {keys[i + 1].tolist()} of track row {i + 1} is "
            f"{what}"
        )
    if not np.all(np.isfinite(data)):
        col = _first_bad(~np.isfinite(data).all(axis=0))
        raise DatasetError(f"corrupt dataset file '{where}': non-finite value in tracks_data column {col}")


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes (hex), read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def check_split_digest(root: str | os.PathLike, split: str, fmt: str, meta: dict) -> None:
    """The split file's SHA-256 against the one ``meta.json`` records (``sha256``); a one-line
    DatasetError if it differs or is not recorded."""
    path = split_path(root, split, fmt)
    recorded = (meta.get("sha256") or {}).get(split)
    if recorded is None:
        raise DatasetError(
            f"'{Path(root) / META_FILE}' records no sha256 for the {split} split: not a dataset the recorder "
            "or converter wrote; write it again (datagen/record.py, datagen/convert.py)"
        )
    actual = file_sha256(path)
    if actual != recorded:
        raise DatasetError(
            f"dataset file '{path}' has SHA-256 {actual[:16]}..., its meta.json records {str(recorded)[:16]}...: "
            "the file was changed or damaged after it was written; write the dataset again"
        )


def load_meta(root: str | os.PathLike) -> dict | None:
    path = Path(root) / META_FILE
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"corrupt '{path}': {exc}") from None
    if not isinstance(meta, dict):
        raise DatasetError(
            f"corrupt '{path}': holds a JSON {type(meta).__name__}, not an object; write the dataset again "
            "(datagen/record.py, datagen/convert.py)"
        )
    return meta
