import numpy as np
import pytest
from scipy.io import loadmat

from datagen.dataset import DatasetError, SplitData, Tracks, load_split, split_path, write_split
from datagen.tables import FlowTables, SampleSpec, split_by_entry, split_meta, split_tables


def _tiny_split(grid_cells=3):
    tracks = {
        (1, 1): np.vstack([np.arange(10, 20), np.full(10, -4.8), np.arange(10) * 2.5]),
        (1, 3): np.vstack([np.arange(12, 30), np.full(18, -1.6), 5 + np.arange(18) * 2.4]),
        (2, 2): np.vstack([np.arange(0, 5), np.full(5, -8.0), np.arange(5) * 1.0]),
    }
    traj = np.zeros((2, 8 + 3 * grid_cells))
    traj[0, :8] = [1, 1, 15, -4.8, 12.5, 1, 1, 1]
    traj[0, 8 + 1] = 3
    traj[1, :8] = [2, 2, 3, -8.0, 3.0, 0, 2, 2]
    return SplitData(traj, Tracks.from_dict(tracks))


@pytest.mark.parametrize("fmt", ["npz", "mat"])
def test_round_trip_and_byte_determinism(tmp_path, fmt):
    split = _tiny_split()
    a, b = tmp_path / f"a.{fmt}", tmp_path / f"b.{fmt}"
    write_split(a, split, fmt)
    write_split(b, split, fmt)
    assert a.read_bytes() == b.read_bytes()
    (tmp_path / "r").mkdir()
    write_split(split_path(tmp_path / "r", "train", fmt), split, fmt)
    back = load_split(tmp_path / "r", "train")
    np.testing.assert_array_equal(back.traj, split.traj)
    np.testing.assert_array_equal(back.tracks.keys, split.tracks.keys)
    np.testing.assert_array_equal(back.tracks.data, split.tracks.data)
    np.testing.assert_array_equal(back.tracks.get(1, 3), split.tracks.get(1, 3))


def test_mat_layout_is_the_reference_one(tmp_path):
    split = _tiny_split()
    write_split(tmp_path / "TrainSet.mat", split, "mat")
    m = loadmat(tmp_path / "TrainSet.mat")
    assert m["traj"].shape == split.traj.shape
    assert m["tracks"].shape == (2, 3)  # (n_datasets, max vehId)
    np.testing.assert_array_equal(m["tracks"][0, 2], split.tracks.get(1, 3))
    assert m["tracks"][0, 1].size == 0  # (1, 2) does not exist


def test_tracks_find_is_vectorised_and_reports_missing():
    t = _tiny_split().tracks
    np.testing.assert_array_equal(t.find(np.array([1, 2, 1, 3]), np.array([3, 2, 2, 1])), [1, 2, -1, -1])


def test_missing_and_corrupt_files_give_one_line_errors(tmp_path):
    with pytest.raises(DatasetError, match="no dataset"):
        load_split(tmp_path, "train")
    (tmp_path / "TrainSet.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="corrupt dataset file") as exc:
        load_split(tmp_path, "train")
    assert "\n" not in str(exc.value)


def test_time_split_is_disjoint_contiguous_in_entry_time_and_deterministic():
    rng = np.random.default_rng(0)
    ids = rng.permutation(np.arange(1, 101))  # ids not in entry order
    entry = rng.integers(0, 5000, size=100)
    sets = split_by_entry(ids, entry, (0.7, 0.1, 0.2))
    assert [len(sets[s]) for s in ("train", "val", "test")] == [70, 10, 20]
    assert not set(sets["train"]) & set(sets["val"]) and not set(sets["train"]) & set(sets["test"])
    assert not set(sets["val"]) & set(sets["test"])
    assert set(np.concatenate(list(sets.values()))) == set(ids)
    first = dict(zip(ids.tolist(), entry.tolist(), strict=True))
    span = {s: [first[v] for v in sets[s]] for s in sets}
    assert max(span["train"]) <= min(span["val"]) and max(span["val"]) <= min(span["test"])
    again = split_by_entry(ids[::-1].copy(), entry[::-1].copy(), (0.7, 0.1, 0.2))  # no random draw
    for s in sets:
        np.testing.assert_array_equal(sets[s], again[s])


def test_split_keeps_cross_split_neighbours_and_records_its_rule():
    # Vehicle v enters at frame 10 * (101 - v): the highest ids came first. Every vehicle's row names its
    # neighbour id+1 (wrapping): neighbours cross the split boundary.
    n, g = 100, 3
    tracks = {
        (1, v): np.vstack([np.arange(100) + 10 * (n + 1 - v), np.zeros(100), np.arange(100.0)])
        for v in range(1, n + 1)
    }
    traj = np.zeros((n, 8 + 3 * g))
    traj[:, 0], traj[:, 1], traj[:, 2] = 1, np.arange(1, n + 1), 50
    traj[:, 8 + 4] = np.arange(1, n + 1) % n + 1
    ft = FlowTables(1, traj, tracks, n_vehicles=n, dropped_vehicles=0)
    splits = split_tables([ft], SampleSpec())
    assert sorted(splits["train"].traj[:, 1].astype(int)) == list(range(31, 101))  # the first 70 to enter
    assert sorted(splits["test"].traj[:, 1].astype(int)) == list(range(1, 21))
    seen = set()
    for data in splits.values():
        own = set(data.traj[:, 1].astype(int))
        assert not own & seen
        seen |= own
        for nbr in data.traj[:, 8 + 4].astype(int):
            assert data.tracks.get(1, nbr) is not None  # the neighbour's track is there, whatever its split
    assert len(seen) == n
    meta = split_meta([ft], SampleSpec())
    assert meta["rule"].startswith("by time") and meta["fractions"] == [0.7, 0.1, 0.2]
    assert meta["entry_frames"]["1"] == {"train": [10, 700], "val": [710, 800], "test": [810, 1000]}


@pytest.mark.parametrize("fmt", ["npz", "mat"])
def test_a_spooled_traj_writes_the_bytes_of_the_table_in_memory(tmp_path, fmt, monkeypatch):
    # blocks appended with row selections (one empty), read back in pieces smaller than a column: the
    # split file is byte for byte the in-memory table's (scipy's savemat for .mat), the counts the same
    import datagen.spool as spool
    from datagen.job import class_counts

    monkeypatch.setattr(spool, "CHUNK_BYTES", 200)
    rng = np.random.default_rng(0)
    blocks = []
    for ds, n in ((1, 57), (2, 0), (3, 41)):
        b = rng.normal(size=(n, 8 + 3 * 5))
        b[:, 0], b[:, 1] = ds, rng.integers(1, 9, n)
        b[:, 6], b[:, 7] = rng.integers(1, 4, n), rng.integers(1, 3, n)
        blocks.append((b, rng.random(n) < 0.7))
    s = spool.TrajSpool(tmp_path / "traj.spool", 8 + 3 * 5)
    for b, rows in blocks:
        s.append(b, rows)
    traj = np.vstack([b[rows] for b, rows in blocks])
    tracks = _tiny_split().tracks
    write_split(tmp_path / f"memory.{fmt}", SplitData(traj, tracks), fmt)
    write_split(tmp_path / f"spooled.{fmt}", SplitData(s, tracks), fmt)
    assert (tmp_path / f"memory.{fmt}").read_bytes() == (tmp_path / f"spooled.{fmt}").read_bytes()
    assert s.shape == traj.shape and s.counts() == class_counts(traj)
    assert s.vehicles == len(np.unique(traj[:, :2], axis=0))
    if fmt == "mat":
        np.testing.assert_array_equal(loadmat(tmp_path / "spooled.mat")["traj"], traj)


def _corrupt(split: SplitData, case: str) -> SplitData:
    traj, t = split.traj.copy(), split.tracks
    keys, start, length = t.keys.copy(), t.start.copy(), t.length.copy()
    if case == "length":
        length[1] = 10**9
    elif case == "start":
        start[2] = -3
    elif case == "duplicate":
        keys[2] = keys[1]
    elif case == "unsorted":
        keys[[0, 2]] = keys[[2, 0]]
    elif case.startswith("grid"):
        traj[1, 8 + 2] = {"grid_nan": np.nan, "grid_huge": 1e300, "grid_negative": -5.0}[case]
    elif case == "fractional":
        traj[1, 1] = 2.5
    return SplitData(traj, Tracks(keys, start, length, t.data))


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("length", r"track row 1 \(tracks_keys \[1, 3\]\) has tracks_start 10, tracks_length 1000000000"),
        ("start", r"tracks_start of row 2 is -3,"),
        ("duplicate", r"tracks_keys \[1, 3\] of track row 2 is twice"),
        ("unsorted", r"tracks_keys \[1, 3\] of track row 1 is out of order"),
        ("grid_nan", r"traj grid column 2 of row 1 is nan"),
        ("grid_huge", r"traj grid column 2 of row 1 is 1e\+300"),
        ("grid_negative", r"traj grid column 2 of row 1 is -5,"),
        ("fractional", r"vehId of row 1 is 2.5"),
    ],
)
def test_a_corrupt_index_or_grid_is_refused_on_load_naming_the_row(tmp_path, case, message):
    split = _corrupt(_tiny_split(), case)
    write_split(split_path(tmp_path, "train", "npz"), split, "npz")
    with pytest.raises(DatasetError, match=r"TrainSet.npz': .*" + message) as exc:
        load_split(tmp_path, "train")
    assert "\n" not in str(exc.value)


def test_split_digest_and_meta_shape_are_checked(tmp_path):
    import json

    from datagen.dataset import check_split_digest, file_sha256, load_meta

    path = split_path(tmp_path, "train", "npz")
    write_split(path, _tiny_split(), "npz")
    meta = {"sha256": {"train": file_sha256(path)}}
    check_split_digest(tmp_path, "train", "npz", meta)
    with open(path, "r+b") as f:  # one byte changed in the file's end
        f.seek(-5, 2)
        f.write(b"\x00")
    with pytest.raises(DatasetError, match=r"TrainSet.npz' has SHA-256 .* its meta.json records"):
        check_split_digest(tmp_path, "train", "npz", meta)
    with pytest.raises(DatasetError, match="records no sha256 for the train split"):
        check_split_digest(tmp_path, "train", "npz", {})
    (tmp_path / "meta.json").write_text(json.dumps([1, 2, 3]))
    with pytest.raises(DatasetError, match=r"meta.json': holds a JSON list, not an object"):
        load_meta(tmp_path)
