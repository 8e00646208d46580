"""Raw NGSIM / highD converters (datagen/convert.py): hand-placed vehicles in small raw files written in the
published formats, checked against the reference preprocessing's rules (NGSIM) and the recorder's frame
(highD); bad input; a converted set trains and evaluates."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, compose_config
from raw_formats import (
    PORTAL_HEADER,
    HighdRecording,
    HighdVehicle,
    NgsimVehicle,
    ngsim_rows,
    portal_fields,
    synthetic_highd_recording,
    write_highd,
    write_ngsim,
    write_portal,
)
from scipy.io import loadmat

from datagen import highd
from datagen.conversion import ConvertError, convert
from datagen.dataset import N_TRAJ_META, load_meta, load_split
from datagen.grid import GridSpec, social_grid
from datagen.highd import HighdError
from datagen.labels import BRAKING, KEEP, LEFT_CHANGE, NORMAL, RIGHT_CHANGE, LabelSpec, longitudinal_labels
from datagen.ngsim import PERIODS, NgsimError

NGSIM_GRID = 13


def run_convert(source: str, raw: Path, out: Path, *extra: str) -> dict:
    return convert(
        compose_config(
            "convert", [f"source={source}", f"raw_dir={raw}", f"out_dir={out}", "progress=false", *extra]
        )
    )


def vehicle(vid: int, lane, y, f0: int = 100, n: int | None = None) -> NgsimVehicle:
    """A vehicle on the NGSIM section: ``lane`` and ``y`` (ft) per frame (or constant), 12 ft lanes."""
    y = np.asarray(y, dtype=np.float64)
    n = n or len(y)
    lane = np.broadcast_to(np.asarray(lane), (n,)).astype(np.int64)
    return NgsimVehicle(vid, f0 + np.arange(n), (lane - 0.5) * 12.0, np.broadcast_to(y, (n,)), lane)


def rows_of(split, veh: int, ds: int | None = None) -> np.ndarray:
    t = split.traj
    sel = t[:, 1] == veh
    if ds is not None:
        sel &= t[:, 0] == ds
    return t[sel]


# ---------------------------------------------------------------------------------------------- NGSIM
@pytest.fixture(scope="module")
def ngsim_labels(tmp_path_factory):
    """US-101 07:50: vehicle 1 changes lane 2 -> 1 (a LEFT change: ids grow to the right) at its row 100
    (frame 200), vehicle 2 drops from 4 to 2 ft per frame at row 120 (frame 220), vehicle 3 rolls back
    0.1 ft per frame over rows 60..100 and then drives on; vehicles 4..10 keep lane and speed."""
    tmp = tmp_path_factory.mktemp("ngsim_labels")
    k = np.arange(200)
    vs = [
        vehicle(1, np.where(k < 100, 2, 1), 100 + 3.0 * k),
        vehicle(2, 3, 300 + np.where(k <= 120, 4.0 * k, 480 + 2.0 * (k - 120))),
        vehicle(
            3,
            4,
            200 + np.where(k < 60, 2.0 * k, np.where(k < 100, 120 - 0.1 * (k - 60), 116 + 2.0 * (k - 100))),
        ),
    ]
    vs += [vehicle(v, 1 + v % 5, 50.0 * v + 3.0 * k) for v in range(4, 11)]
    rows = ngsim_rows(vs)
    raw = tmp / "raw"
    write_ngsim(raw / "trajectories-0750am-0805am.txt", rows)
    out = tmp / "out"
    meta = run_convert("ngsim", raw, out)
    return out, meta, vs


def test_ngsim_lane_change_labels_the_4s_window(ngsim_labels):
    out, _, _ = ngsim_labels
    r = rows_of(load_split(out, "train"), 1)
    frames, lat = r[:, 2], r[:, 6]
    # edge filter: the track's 31st frame (130) <= t and its last frame (299) > t + 1
    np.testing.assert_array_equal(frames, np.arange(130, 298))
    expected = np.where((frames >= 200 - 40) & (frames < 200 + 40), LEFT_CHANGE, KEEP)
    np.testing.assert_array_equal(lat, expected)
    assert set(r[:, 5]) == {1, 2}


def test_ngsim_braking_by_the_reference_ratio_rule(ngsim_labels):
    out, _, vs = ngsim_labels
    train = load_split(out, "train")
    r = rows_of(train, 2)
    # v_fut / v_hist < 0.8: before the drop at row B = 120, v_fut = (4 (B - k) + 2 (k + 50 - B)) / 50 over
    # v_hist = 4 is below 0.8 when B - k < 30; after it, 2 over v_hist = (4 (30 - (k - B)) + 2 (k - B)) / 30
    # is below 0.8 when k - B < 22.5. Rows 91..142, frames 191..242.
    expected = np.where((r[:, 2] >= 191) & (r[:, 2] <= 242), BRAKING, NORMAL)
    np.testing.assert_array_equal(r[:, 7], expected)
    # The reference's literal ratio also calls braking a past speed below 0 (NGSIM's standstill jitter)
    # followed by driving on; the recorder's rule (a positive past speed) does not.
    r3 = rows_of(train, 3)
    at = r3[r3[:, 2] == 200][0]
    assert at[7] == BRAKING
    assert longitudinal_labels(vs[2].y, LabelSpec())[100] == NORMAL
    assert longitudinal_labels(vs[2].y, LabelSpec(), speed_ratio=True)[100] == BRAKING


def test_ngsim_neighbours_land_in_the_reference_cells(tmp_path):
    # I-80 16:00 (dsId 4); everyone at 3 ft per frame, so the offsets hold over the whole track.
    k = np.arange(100)
    place = {
        1: (3, 500.0),
        2: (2, 530.0),
        3: (3, 455.0),
        4: (4, 507.4),
        5: (2, 589.9),
        6: (2, 591.0),
        7: (5, 500.0),
        8: (2, 440.0),
        9: (2, 442.0),
        10: (7, 600.0),
    }
    vs = [vehicle(v, lane, y0 + 3.0 * k) for v, (lane, y0) in place.items()]
    raw = tmp_path / "raw"
    write_ngsim(raw / "i80-1600-1615.txt", ngsim_rows(vs))
    run_convert("ngsim", raw, tmp_path / "out", "format=npz")
    row = rows_of(load_split(tmp_path / "out", "train"), 1)
    row = row[row[:, 2] == 150][0]
    assert row[0] == 4
    grid = row[N_TRAJ_META:].astype(int)
    expected = np.zeros(3 * NGSIM_GRID, dtype=int)
    # the reference's 1 + round((y + 90) / 15) within +-90 ft: left lane (id 2) cells 1..13, own 14..26,
    # right 27..39 (here from 0)
    expected[0 + 8] = 2  # 30 ft ahead, left
    expected[0 + 12] = 5  # 89.9 ft ahead, left (591 ft, 91 ahead, is outside)
    expected[0 + 2] = 9  # 60 and 58 ft behind, left: both round into one cell, the later file row (9) wins
    expected[NGSIM_GRID + 3] = 3  # 45 ft behind, own lane
    expected[2 * NGSIM_GRID + 6] = 4  # 7.4 ft ahead, right
    np.testing.assert_array_equal(grid, expected)
    # the recorder's rule (no priority) would keep vehicle 8, exactly at its cell's center
    assert (
        social_grid(
            np.array([3, 2, 2]),
            np.array([500.0, 440.0, 442.0]),
            np.array([1, 8, 9]),
            GridSpec(13, 15.0, 3, -1),
            np.array([0]),
        )[0, 2]
        == 8
    )
    # I-80 keeps lane 7 (its on-ramp)
    assert set(rows_of(load_split(tmp_path / "out", "test"), 10)[:, 5]) == {7}


def test_ngsim_lanes_split_and_tracks_follow_the_reference(tmp_path):
    k = np.arange(60)
    vs = [vehicle(v, 1 + v % 8, 20.0 * v + 2.0 * k) for v in range(1, 16)]  # lanes 1..8 on US-101
    raw = tmp_path / "raw"
    write_ngsim(raw / "us101-0805-0820.txt", ngsim_rows(vs))
    meta = run_convert("ngsim", raw, tmp_path / "out")
    splits = {s: load_split(tmp_path / "out", s) for s in ("train", "val", "test")}
    ids = {s: set(d.traj[:, 1].astype(int)) for s, d in splits.items()}
    # max id 15: round(0.7 * 15) = round(10.5) = 11 (half away from zero), round(0.8 * 15) = 12
    assert ids == {"train": set(range(1, 12)), "val": {12}, "test": {13, 14, 15}}
    assert meta["datasets"][0]["split_ids"] == [11, 12] and meta["datasets"][0]["dsId"] == 2
    for s, d in splits.items():
        assert set(d.tracks.keys[:, 1]) == ids[s] and set(d.tracks.keys[:, 0]) == {2}  # own vehicles only
        assert set(d.traj[:, 5]) <= {1, 2, 3, 4, 5, 6}  # US-101: 7 and 8 merged into 6
        # edge filter: frames 130..157 of tracks 100..159
        assert d.traj[:, 2].min() == 130 and d.traj[:, 2].max() == 157
    lanes_in = {v.vid: int(v.lane[0]) for v in vs}
    for v, lane in lanes_in.items():
        s = next(s for s in ids if v in ids[s])
        assert set(rows_of(splits[s], v)[:, 5]) == {min(lane, 6)}
    # the reference's .mat layout: traj (N, 8 + 39), tracks a (dsId, vehId) cell array of [frame; X; Y]
    m = loadmat(tmp_path / "out" / "TrainSet.mat")
    assert m["traj"].shape[1] == 47 and m["tracks"].shape == (2, 11)
    t = m["tracks"][1, 4]
    np.testing.assert_allclose(t, np.vstack([100 + k, vs[4].x, vs[4].y]))
    assert m["tracks"][0, 0].size == 0


def test_ngsim_a_repeated_frame_takes_the_labels_of_its_first_row(tmp_path):
    # Frame 150 appears twice (rows 50 and 51 of the track); the lane changes 2 -> 1 at row 91, so row 51
    # is the first of the +-40-row window. The reference labels each row at its frame's first row (50).
    frames = np.r_[np.arange(100, 151), 150, np.arange(151, 300)]
    k = np.arange(len(frames))
    v = NgsimVehicle(1, frames, np.full(len(k), 18.0), 100 + 3.0 * k, np.where(k < 91, 2, 1))
    others = [vehicle(i, 3, 50.0 * i + 3.0 * np.arange(200)) for i in range(2, 11)]
    raw = tmp_path / "raw"
    write_ngsim(raw / "us101-0820-0835.txt", ngsim_rows([v, *others]))
    run_convert("ngsim", raw, tmp_path / "out", "format=npz")
    r = rows_of(load_split(tmp_path / "out", "train"), 1)
    assert list(r[r[:, 2] == 150][:, 6]) == [KEEP, KEEP]
    assert r[r[:, 2] == 151][0, 6] == LEFT_CHANGE and r[r[:, 2] == 149][0, 6] == KEEP


def test_ngsim_conversion_is_byte_deterministic(tmp_path, ngsim_labels):
    out, meta, _ = ngsim_labels
    again = run_convert("ngsim", out.parent / "raw", tmp_path / "again")
    assert again["digest"] == meta["digest"]
    assert (
        meta["source"]["name"] == "ngsim" and meta["units"]["length"] == "ft" and meta["frame_rate_hz"] == 10
    )
    assert (
        meta["datasets"][0]["file"] == "trajectories-0750am-0805am.txt"
        and len(meta["datasets"][0]["sha256"]) == 64
    )


def test_ngsim_bad_inputs_are_one_line_errors_and_write_nothing(tmp_path):
    k = np.arange(60)
    good = ngsim_rows([vehicle(v, 1 + v % 3, 20.0 * v + 2.0 * k) for v in range(1, 11)])
    out = tmp_path / "out"

    def fails(raw: Path, match: str, exc=NgsimError, *extra):
        with pytest.raises(exc, match=match) as e:
            run_convert("ngsim", raw, out, *extra)
        assert "\n" not in str(e.value)
        assert not out.exists()

    a = tmp_path / "a"
    write_ngsim(a / "us101-0750-0805.txt", good)
    write_ngsim(a / "trajectories-0400.txt", good)
    fails(
        a,
        r"trajectories-0400.txt': not an NGSIM .* expected .*trajectories-0750am-0805am.txt or "
        r"us101-0750-0805.txt.*trajectories-0515-0530.txt or i80-1715-1730.txt",
    )
    b = tmp_path / "b"
    write_ngsim(b / "us101-0750-0805.txt", good)
    write_ngsim(b / "trajectories-0750am-0805am.txt", good)
    fails(b, "are both period us101-0750-0805")
    c = tmp_path / "c"
    c.mkdir()
    lines = (write_ngsim(tmp_path / "x.txt", good)).read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:17])
    (c / "i80-1700-1715.txt").write_text("\n".join(lines) + "\n")
    fails(c, r"i80-1700-1715.txt': line 3 has fewer than the 18 columns")
    d = tmp_path / "d"
    d.mkdir()
    (d / "i80-1700-1715.txt").write_text("Vehicle_ID,Frame_ID,Local_X\n1,2,3\n")
    fails(d, r"i80-1700-1715.txt': line 1 is neither NGSIM trajectory data nor its header")
    e = tmp_path / "e"
    metres = good.copy()
    metres[:, [4, 5, 8, 9]] *= 0.3048
    write_ngsim(e / "i80-1700-1715.txt", metres)
    fails(e, r"i80-1700-1715.txt': median vehicle length 4.6\d looks like metres")
    fails(tmp_path / "nothing", "raw_dir .* is not a folder", ConvertError)
    with pytest.raises(
        ConvertError, match=r"raw_dir is not set: python datagen/convert.py source=ngsim raw_dir=DIR"
    ):
        convert(compose_config("convert", [f"out_dir={out}"]))
    with pytest.raises(
        ConvertError, match=r"source.edge.history_frames must be a whole number >= 0, got 2.5"
    ):
        run_convert("ngsim", a, out, "source.edge.history_frames=2.5")
    # source.files picks files in raw_dir, past ones it does not recognise
    meta = run_convert("ngsim", a, out, "source.files=[us101-0750-0805.txt]")
    assert [d["file"] for d in meta["datasets"]] == ["us101-0750-0805.txt"]
    shutil.rmtree(out)
    # a failed run leaves an older dataset as it was
    write_ngsim(tmp_path / "ok" / "us101-0750-0805.txt", good)
    run_convert("ngsim", tmp_path / "ok", out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(NgsimError):
        run_convert("ngsim", e, out)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # the command line: one line on stderr, non-zero exit
    p = subprocess.run(
        [sys.executable, "datagen/convert.py", "source=ngsim", f"raw_dir={c}", f"out_dir={tmp_path / 'cli'}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode != 0 and not (tmp_path / "cli").exists()
    assert p.stderr.strip().splitlines() == [
        f"error: '{c / 'i80-1700-1715.txt'}': line 3 has fewer than the 18 columns of NGSIM (1 such lines)"
    ]


# ---------------------------------------------------------------- NGSIM as the data portal's CSV
def portal_vehicles(n: int = 10, f0: int = 100, frames: int = 60) -> list[NgsimVehicle]:
    k = np.arange(frames)
    return [vehicle(v, 1 + v % 5, 20.0 * v + 3.0 * k, f0=f0) for v in range(1, n + 1)]


def arterial_fields(location: str, n: int) -> list[list[str]]:
    """Rows of an arterial: the zones, intersection, section, direction and movement filled in."""
    base = ngsim_rows([vehicle(1, 2, 10.0 + np.arange(n), f0=5)])
    fields = portal_fields(base, PERIODS[0], location=location)
    for f in fields:
        f[14:20] = ["101", "201", "3", "4", "1", "2"]
    return fields


def test_ngsim_portal_csv_locations_duplicates_and_periods(tmp_path, capsys):
    # US-101 07:50 and 08:05 and I-80 16:00 in one file, vehicle ids restarting in each period; vehicle 11
    # of 07:50 is first seen 1 s before 08:05 and drives on for 6 s past it (it stays in 07:50), vehicle 12
    # 60 s before 07:50 (inside the margin: 07:50); arterial rows, 4 duplicated rows, NA, mixed case.
    p1, p2, p4 = PERIODS[0], PERIODS[1], PERIODS[3]
    k = np.arange(70)
    boundary = vehicle(11, 2, 500.0 + 3.0 * k, f0=100)
    fields = portal_fields(ngsim_rows(portal_vehicles()), p1)
    fields += portal_fields(ngsim_rows([boundary]), p1, start_s=15 * 60 - 1.0)
    fields += portal_fields(ngsim_rows([vehicle(12, 3, 40.0 + 3.0 * k)]), p1, start_s=-60.0)
    fields += portal_fields(ngsim_rows(portal_vehicles(8)), p2)
    fields += portal_fields(ngsim_rows(portal_vehicles(9)), p4)
    fields += arterial_fields("lankershim", 7) + arterial_fields("peachtree", 5)
    fields += [fields[3], fields[40], fields[700], fields[3]]
    order = np.random.default_rng(0).permutation(len(fields))
    raw = tmp_path / "raw"
    write_portal(raw / "Next_Generation_Simulation__NGSIM__Vehicle_Trajectories_and_Supporting_Data.csv",
                 [fields[i] for i in order])  # fmt: skip
    assert "NA,NA,NA,NA,NA,NA" in (raw / next(iter(p.name for p in raw.iterdir()))).read_text()
    capsys.readouterr()
    meta = run_convert("ngsim", raw, tmp_path / "out", "format=npz")
    printed = capsys.readouterr().out
    assert [d["dsId"] for d in meta["datasets"]] == [1, 2, 4]
    assert [d["vehicles"] for d in meta["datasets"]] == [12, 8, 9]
    assert [d["rows"] for d in meta["datasets"]] == [10 * 60 + 2 * 70, 8 * 60, 9 * 60]
    (portal,) = meta["source"]["portal_files"]
    assert portal["rows"] == len(fields)
    assert portal["duplicates_dropped"] == 4 and portal["outside_periods"] == 0
    assert portal["skipped_locations"] == {"lankershim": 7, "peachtree": 5}
    assert portal["periods"] == [p1.key, p2.key, p4.key]
    lines = [ln for ln in printed.splitlines() if "skipped" in ln]
    assert (
        len(lines) == 1 and "lankershim 7, peachtree 5" in lines[0] and "4 duplicate rows dropped" in lines[0]
    )
    splits = [load_split(tmp_path / "out", s) for s in ("train", "val", "test")]
    traj = np.vstack([d.traj for d in splits])
    # vehicle 11 (across 08:05) and 12 (before 07:50) are whole in dsId 1, their tracks too
    for v, n in ((11, 70), (12, 70)):
        rows = traj[traj[:, 1] == v]
        assert set(rows[:, 0]) == {1} and len(rows) == n - 30 - 2
        assert sum(d.tracks.get(1, v) is not None for d in splits) == 1
        assert all(d.tracks.get(2, v) is None for d in splits)
    # the rows of each period are in the text files' order (by vehicle, then frame) although shuffled
    for ds in (1, 2, 4):
        assert np.any(traj[:, 0] == ds)
        for d in splits:
            sel = d.traj[d.traj[:, 0] == ds]
            assert np.all(np.diff(sel[:, 1] * 1e6 + sel[:, 2]) > 0)


def test_ngsim_text_files_and_their_portal_csv_convert_to_identical_sets(tmp_path):
    # the same rows as two text files and as one portal CSV (shuffled, with duplicates and arterial rows),
    # plain, gzip and zip: the split files are byte-identical
    k = np.arange(200)
    us = [vehicle(1, np.where(k < 100, 2, 1), 100 + 3.0 * k), vehicle(2, 7, 300 + 4.0 * k)]
    us += [vehicle(v, 1 + v % 6, 50.0 * v + 2.5 * k) for v in range(3, 13)]
    i80 = [
        vehicle(v, 1 + v % 7, 30.0 * v + 2.0 * k[:150] * (1 + 0.5 * (k[:150] > 70)), f0=40)
        for v in range(1, 15)
    ]
    text = tmp_path / "text"
    write_ngsim(text / PERIODS[0].distributed, ngsim_rows(us))
    write_ngsim(text / PERIODS[4].distributed, ngsim_rows(i80))
    ref = run_convert("ngsim", text, tmp_path / "out_text")
    fields = portal_fields(ngsim_rows(us), PERIODS[0]) + portal_fields(ngsim_rows(i80), PERIODS[4])
    fields += arterial_fields("peachtree", 9) + fields[10:30]
    shuffled = [fields[i] for i in np.random.default_rng(1).permutation(len(fields))]
    for name in ("all.csv", "all.csv.gz", "all.zip"):
        raw = tmp_path / name.replace(".", "_")
        write_portal(raw / name, shuffled, header=tuple(h.lower() for h in PORTAL_HEADER))
        out = tmp_path / f"out_{raw.name}"
        meta = run_convert("ngsim", raw, out)
        assert meta["digest"] == ref["digest"]
        assert meta["counts"] == ref["counts"]
        for f in ("TrainSet.mat", "ValSet.mat", "TestSet.mat"):
            assert (out / f).read_bytes() == (tmp_path / "out_text" / f).read_bytes()
        assert meta["source"]["portal_files"][0]["duplicates_dropped"] == 20
    assert [d["dsId"] for d in ref["datasets"]] == [1, 5]


def test_ngsim_portal_bad_inputs_are_one_line_errors_and_write_nothing(tmp_path):
    good = portal_fields(ngsim_rows(portal_vehicles()), PERIODS[0])
    out = tmp_path / "out"

    def fails(raw: Path, match: str, exc=NgsimError, *extra):
        with pytest.raises(exc, match=match) as e:
            run_convert("ngsim", raw, out, *extra)
        assert "\n" not in str(e.value)
        assert not out.exists()

    no_lane = tuple(h for h in PORTAL_HEADER if h != "Lane_ID")
    write_portal(tmp_path / "a" / "us101.csv", [f[:13] + f[14:] for f in good], header=no_lane)
    fails(tmp_path / "a", r"us101.csv': not the NGSIM data portal's CSV: no column lane_id")
    write_portal(tmp_path / "b" / "lankershim.csv", arterial_fields("lankershim", 40))
    fails(tmp_path / "b", r"lankershim.csv': no rows of us-101 or i-80 \(rows by location: lankershim 40\)")
    holes = [list(f) for f in good]
    holes[7][5] = "NA"
    write_portal(tmp_path / "c" / "x.csv.gz", holes)
    fails(tmp_path / "c", r"x.csv.gz': line 9 \(us-101\) has no local_y")
    late = portal_fields(ngsim_rows(portal_vehicles()), PERIODS[0], start_s=-3600.0)
    write_portal(tmp_path / "d" / "x.csv", late)
    fails(tmp_path / "d", r"x.csv': none of its 600 US-101 / I-80 rows lies in the six periods' windows")
    e = tmp_path / "e"
    write_portal(e / "x.csv", good)
    write_ngsim(e / PERIODS[0].distributed, ngsim_rows(portal_vehicles()))
    fails(e, r"x.csv' and .*trajectories-0750am-0805am.txt' both hold period us101-0750-0805", ConvertError)
    (tmp_path / "f").mkdir()
    (tmp_path / "f" / PERIODS[0].distributed).write_text((e / "x.csv").read_text())
    fails(tmp_path / "f", r"line 1 is neither NGSIM trajectory data nor its header.*a \.csv name")
    # the file picked by source.files converts; the text file beside it is left out
    meta = run_convert("ngsim", e, out, "source.files=[x.csv]")
    assert [d["file"] for d in meta["datasets"]] == ["x.csv"]


# ---------------------------------------------------------------------------------------------- highD
MARK_UP = (4.0, 8.0, 12.0, 16.0)  # upper half: lane centres 6, 10, 14 (14 next to the median)
MARK_LO = (20.0, 24.0, 28.0, 32.0)  # lower half: lane centres 22 (next to the median), 26, 30


def hd_vehicle(
    vid: int,
    direction: int,
    y_center,
    x_front0: float,
    speed: float = 30.0,
    seconds: float = 20.0,
    width: float = 4.5,
    height: float = 2.0,
) -> HighdVehicle:
    """A vehicle at 25 Hz from frame 1 (t = frame / 25 s), its front bumper at ``x_front0`` at frame 0."""
    frames = np.arange(1, int(seconds * 25) + 1)
    t = frames / 25.0
    yc = y_center(t) if callable(y_center) else np.full(len(t), float(y_center))
    if direction == 2:
        x = x_front0 + speed * t - width  # driving right: the front is the box's right edge
    else:
        x = x_front0 - speed * t  # driving left: the front is the box's left edge
    return HighdVehicle(vid, frames, x, yc - height / 2, direction, width, height)


def carriageways(raw: Path, rid: int = 1, stride: int = 1) -> dict[int, highd.CarriagewayTables]:
    rec = highd.read_recording(rid, highd.find_recordings(raw)[rid])
    cfg = compose_config("convert", ["source=highd", f"source.samples.anchor_stride={stride}"]).source
    rules = highd.HighdRules(
        GridSpec(),
        LabelSpec(**{k: v for k, v in cfg.labels.items() if k != "_target_"}),
        highd.SampleSpec(30, 1, stride),
        10,
    )
    return {cw.direction: highd.carriageway_tables(cw, rules) for cw in highd.carriageways(rec, 10)}


def test_highd_both_directions_map_to_forward_and_left_positive(tmp_path):
    vs = [
        hd_vehicle(1, 2, 22.0, 20.0),  # lower half, lane next to the median
        hd_vehicle(2, 2, 30.0, 20.0),  # lower half, outer lane
        hd_vehicle(3, 1, 14.0, 700.0),  # upper half, lane next to the median
        hd_vehicle(4, 1, 6.0, 700.0),  # upper half, outer lane
    ]
    write_highd(tmp_path, HighdRecording(1, vs, upper=MARK_UP, lower=MARK_LO))
    cw = carriageways(tmp_path)
    x_max = max(float(np.max(v.x + v.width)) for v in vs)
    for v, lateral, lane in ((vs[0], -2.0, 2), (vs[1], -10.0, 0), (vs[2], -2.0, 2), (vs[3], -10.0, 0)):
        t = cw[v.direction]
        assert t.cw.ds_id == v.direction  # recording 1: dsId 2 (1 - 1) + drivingDirection
        trk = t.tracks[(v.direction, v.vid)]
        frame, lat, lon = trk
        assert np.all(np.diff(frame) == 1)
        # 10 Hz: 30 m/s is 3 m per frame, forwards in both directions (positions in the csv are to 1 cm)
        np.testing.assert_allclose(np.diff(lon), 3.0, atol=0.011)
        np.testing.assert_allclose(lat, lateral, atol=0.006)  # left of the carriageway's left edge: negative
        # the front bumper: lower half x + width, upper half (the image's extent) - x
        x_front = 20.0 + 30.0 * frame / 10.0 if v.direction == 2 else x_max - (700.0 - 30.0 * frame / 10.0)
        np.testing.assert_allclose(lon, x_front, atol=0.006)
        r = t.traj[t.traj[:, 1] == v.vid]
        assert len(r) and set(r[:, 5]) == {lane}  # lanes from the markings, 0 the rightmost
    assert [round(m, 6) for m in cw[1].cw.road.markings] == [-12.0, -8.0, -4.0, 0.0]
    assert [round(m, 6) for m in cw[2].cw.road.markings] == [-12.0, -8.0, -4.0, 0.0]


def test_highd_lane_change_and_neighbours_by_the_recorder_rules(tmp_path):
    # Lower half at 15 m/s for 30 s. Vehicle 1 moves from the outer lane (centre 30) to the middle one
    # (26) between 18.05 s and 22.05 s, crossing the marking at 28 m at 20.05 s: its first 10 Hz frame in
    # the middle lane is 201. Vehicle 2 is 18 m ahead in the outer lane, 3 is 9 m behind in the middle
    # lane, 4 beside in the lane next to the median (two lanes left), 5 on the other carriageway.
    def a_path(t):
        return 30.0 - 4.0 * np.clip((t - 18.05) / 4.0, 0.0, 1.0)

    vs = [
        hd_vehicle(1, 2, a_path, 20.0, 15.0, 30.0),
        hd_vehicle(2, 2, 30.0, 38.0, 15.0, 30.0),
        hd_vehicle(3, 2, 26.0, 11.0, 15.0, 30.0),
        hd_vehicle(4, 2, 22.0, 20.0, 15.0, 30.0),
        hd_vehicle(5, 1, 14.0, 500.0, 15.0, 30.0),
    ]
    write_highd(tmp_path, HighdRecording(1, vs, upper=MARK_UP, lower=MARK_LO))
    t = carriageways(tmp_path)[2]
    r = t.traj[t.traj[:, 1] == 1]
    frames = r[:, 2]
    assert frames.min() == 31  # 3 s of history (the track starts at frame 1)
    np.testing.assert_array_equal(r[:, 5], np.where(frames >= 201, 1, 0))
    np.testing.assert_array_equal(r[:, 6], np.where((frames >= 161) & (frames <= 240), LEFT_CHANGE, KEEP))
    g = GridSpec()
    row = r[frames == 100][0, N_TRAJ_META:].astype(int)
    expected = np.zeros(g.size, dtype=int)
    expected[g.cell_index(0, 18.0)] = 2  # own lane, 4 cells of 4.5 m ahead: flat 49 + 24 + 4
    expected[g.cell_index(+1, -9.0)] = 3  # left lane, 2 cells behind: flat 24 - 2
    assert g.cell_index(0, 18.0) == 77 and g.cell_index(+1, -9.0) == 22
    np.testing.assert_array_equal(row, expected)
    # after the change vehicle 3 is in its own lane, 9 m behind, and 4 is in the left lane
    row = r[frames == 260][0, N_TRAJ_META:].astype(int)
    assert (
        row[g.cell_index(0, -9.0)] == 3
        and row[g.cell_index(+1, 0.0)] == 4
        and row[g.cell_index(-1, 18.0)] == 2
    )
    assert (
        np.all(t.traj[:, 0] == 2) and 5 not in t.traj[:, N_TRAJ_META:]
    )  # the other carriageway is not a neighbour
    assert RIGHT_CHANGE not in r[:, 6]


@pytest.fixture(scope="module")
def highd_raw(tmp_path_factory) -> Path:
    raw = tmp_path_factory.mktemp("highd_raw")
    for rid in (1, 2, 3):
        write_highd(raw, synthetic_highd_recording(rid, duration_s=160.0 if rid == 1 else 40.0, seed=rid))
    return raw


def test_highd_splits_are_disjoint_by_time_and_by_recording(tmp_path, highd_raw):
    meta = run_convert(
        "highd",
        highd_raw,
        tmp_path / "time",
        "source.recordings=[1]",
        "source.split.fractions=[0.5,0.25,0.25]",
    )
    splits = {s: load_split(tmp_path / "time", s) for s in ("train", "val", "test")}
    c1, c2 = meta["source"]["split"]["frame_cuts"]["01"]
    owners: dict = {}
    for s, d in splits.items():
        targets = {tuple(k) for k in d.traj[:, :2].astype(int)}
        for key in targets:
            assert key not in owners, (key, s, owners.get(key))
            owners[key] = s
            trk = d.tracks.get(*key)
            lo, hi = {"train": (-np.inf, c1), "val": (c1, c2), "test": (c2, np.inf)}[s]
            assert lo <= trk[0, 0] and trk[0, -1] < hi  # the whole track inside its split's time
        # every neighbour a grid names has its track in the split
        ids = np.unique(d.traj[:, N_TRAJ_META:])
        assert len(ids) > 1
        for ds in np.unique(d.traj[:, 0]).astype(int):
            named = np.unique(d.traj[d.traj[:, 0] == ds, N_TRAJ_META:])
            assert np.all(d.tracks.find(np.full(len(named[named > 0]), ds), named[named > 0]) >= 0)
    assert meta["source"]["split"]["vehicles_in_no_split"] > 0 and set(owners.values()) == {
        "train",
        "val",
        "test",
    }
    meta = run_convert(
        "highd",
        highd_raw,
        tmp_path / "rec",
        "source.split.by=recording",
        "source.split.fractions=[0.4,0.3,0.3]",
    )
    assert meta["source"]["split"]["recordings"] == {"train": [1], "val": [2], "test": [3]}
    for s, rid in (("train", 1), ("val", 2), ("test", 3)):
        d = load_split(tmp_path / "rec", s)
        assert set(np.unique(d.traj[:, 0]).astype(int)) == {2 * (rid - 1) + 1, 2 * (rid - 1) + 2}
        assert set(d.tracks.keys[:, 0]) == {2 * (rid - 1) + 1, 2 * (rid - 1) + 2}
    with pytest.raises(
        HighdError,
        match=r"split.by=recording: 2 recording\(s\) leave the test split empty; convert at least 6 "
        r"recordings",
    ):
        run_convert(
            "highd", highd_raw, tmp_path / "two", "source.split.by=recording", "source.recordings=[1,2]"
        )
    assert not (tmp_path / "two").exists()


def test_highd_bad_inputs_are_one_line_errors_and_write_nothing(tmp_path):
    rec = synthetic_highd_recording(1, duration_s=20.0, seed=0)
    out = tmp_path / "out"

    def fails(raw: Path, match: str, exc=HighdError):
        with pytest.raises(exc, match=match) as e:
            run_convert("highd", raw, out)
        assert "\n" not in str(e.value) and not out.exists()

    a = tmp_path / "a"
    write_highd(a, rec)
    write_highd(a, synthetic_highd_recording(2, duration_s=20.0), drop=("recordingMeta",))
    fails(a, r"02_tracks.csv': recording 02 has no 02_recordingMeta.csv")
    b = tmp_path / "b"
    p = write_highd(b, rec)["tracks"]
    import pandas as pd

    pd.read_csv(p).drop(columns=["y"]).to_csv(p, index=False)
    fails(b, r"01_tracks.csv': no column y: not a highD tracks file \(its columns: frame, id, x, y, width")
    c = tmp_path / "c"
    p = write_highd(c, rec)["tracksMeta"]
    p.write_bytes(b"\x00\x01garbage\xff\n\x00")
    fails(c, r"01_tracksMeta.csv': not a highD tracksMeta file \('utf-8' codec can't decode")
    p.write_text("1 13 437 1118846980200 16.467 35.381\n2 13 437 1118846980200 16.467 35.381\n")  # NGSIM rows
    fails(c, r"01_tracksMeta.csv': no column id, drivingDirection, class: not a highD tracksMeta file")
    d = tmp_path / "d"
    p = write_highd(d, rec)["tracks"]
    df = pd.read_csv(p)
    df[["x", "y", "width", "height"]] /= 0.3048
    df.to_csv(p, index=False)
    fails(d, r"01_tracks.csv': median vehicle length \d+\.\d+ is not metres \(feet\?\)")
    e = tmp_path / "e"
    p = write_highd(e, rec)["tracks"]
    df = pd.read_csv(p)
    df["y"] /= 0.3048  # lateral positions in feet, markings in metres
    df.to_csv(p, index=False)
    fails(e, r"01_tracks.csv': \d+% of the positions lie off their drivingDirection's lane markings")
    f = tmp_path / "f"
    write_highd(f, rec)
    fails(
        f, r"the val split has no samples \(recordings 01\): convert more data", ConvertError
    )  # 20 s of traffic: no vehicle lies inside the val window
    with pytest.raises(HighdError, match=r"has no recording 07: it holds \[1\]"):
        run_convert("highd", f, out, "source.recordings=[7]")


# ------------------------------------------------------------------------------------- training on it
def test_converted_sets_train_one_tiny_epoch_and_evaluate(tmp_path, ngsim_labels, highd_raw):
    from test_cslstm_train import tiny_cfg

    from cslstm.evaluate import run as evaluate
    from cslstm.train import run as train

    hd = tmp_path / "hd"
    run_convert("highd", highd_raw, hd, "source.recordings=[1]", "source.split.fractions=[0.5,0.25,0.25]")
    for data, root in (("ngsim", ngsim_labels[0]), ("highd", hd)):
        work = tmp_path / data
        side = train(tiny_cfg(work, root, f"data={data}", "trainer.max_epochs=1", "module.pretrain_epochs=0"))
        assert side["dataset"]["digest"] == load_meta(root)["digest"]
        assert side["units"]["length"] == {"ngsim": "ft", "highd": "m"}[data]
        assert np.isfinite(side["test_metrics"]["rmse_m"]["cslstm"]).all()
        res = evaluate(
            compose_config(
                "cslstm_evaluate",
                [
                    f"checkpoint={work / 'ck' / 'cslstm.pt'}",
                    f"data={data}",
                    f"data.root={root}",
                    f"out_dir={work / 'ev'}",
                    "plot=false",
                ],
            )
        )
        assert json.loads((work / "ev" / "metrics.json").read_text())["rmse_m"] == res["rmse_m"]
        assert res["n_samples"] > 0 and np.isfinite(res["rmse_m"]["frozen_time"]).all()


def test_highd_from_the_command_line(tmp_path, highd_raw):
    p = subprocess.run(
        [
            sys.executable,
            "datagen/convert.py",
            "source=highd",
            f"raw_dir={highd_raw}",
            f"out_dir={tmp_path / 'hd'}",
            "source.recordings=[1]",
            "source.split.fractions=[0.5,0.25,0.25]",
            "progress=false",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "converted 2 highd dataset(s)" in p.stdout
    meta = load_meta(tmp_path / "hd")
    assert meta["grid"] == {"cells": 49, "cell_length": 4.5, "lanes": 3, "left_step": 1}
    assert meta["units"]["length"] == "m" and meta["frame_rate_hz"] == 10.0 and meta["format"] == "npz"
    assert [r["id"] for r in meta["source"]["recordings"]] == [1]
    assert len(meta["source"]["recordings"][0]["files"]["tracks"]["sha256"]) == 64


def test_bench_convert_runs_at_a_tiny_size():
    # tests/bench/bench_convert.py end to end on tiny inputs: its last line is the JSON of every part,
    # the portal CSV and the six text periods converting to the same digest
    p = subprocess.run(
        [
            sys.executable,
            "tests/bench/bench_convert.py",
            "--vehicles=12",
            "--no-highd",
            "--portal-rows=60000",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert set(out) >= {"ngsim", "ngsim_six_periods", "ngsim_portal"}
    portal = out["ngsim_portal"]
    assert portal["rows"] == 60000 and portal["digest_equals_text"]
    assert portal["duplicates_dropped"] == portal["duplicates"] > 0 and portal["outside_periods"] == 0
    assert set(portal["skipped_locations"]) == {"lankershim", "peachtree"}
    assert sum(portal["skipped_locations"].values()) == portal["arterial_rows"]
    for part in ("ngsim_six_periods", "ngsim_portal"):
        assert out[part]["peak_rss_mb"] > 0 and out[part]["cpu_s"] > 0


def test_ctrl_c_during_the_write_is_one_line_and_keeps_the_older_dataset(tmp_path, ngsim_labels, monkeypatch):
    from datagen import writer
    from datagen.convert import main

    done, _, _ = ngsim_labels
    out = tmp_path / "out"
    shutil.copytree(done, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    written = []

    def write_then_interrupt(path, split, fmt):
        if written:
            raise KeyboardInterrupt  # Ctrl-C once the first split file is written
        written.append(path)
        real_write(path, split, fmt)

    real_write = writer.write_split
    monkeypatch.setattr(writer, "write_split", write_then_interrupt)
    cfg = compose_config(
        "convert", ["source=ngsim", f"raw_dir={done.parent / 'raw'}", f"out_dir={out}", "progress=false"]
    )
    with pytest.raises(SystemExit) as exc:
        main.__wrapped__(cfg)
    assert str(exc.value) == f"interrupted; '{out}' keeps its older dataset, untouched; nothing new was written"
    assert written and {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no stage left beside it
