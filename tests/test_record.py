"""The recorder end to end on tens of seconds of real SUMO traffic, and its handling of bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, SHORT_RECORDING, compose_config
from hydra.utils import instantiate
from scipy.io import loadmat

from datagen.dataset import load_meta, load_split
from datagen.grid import GridSpec
from datagen.job import ConfigError, parse_job, record
from datagen.labels import LabelSpec
from datagen.road import Road
from datagen.scenario import Flow
from datagen.tables import SampleSpec

ROAD = instantiate(compose_config("record").road)


def test_short_recording_has_sane_values(recorded_dataset):
    meta = load_meta(recorded_dataset)
    assert meta["units"]["length"] == "m" and meta["frame_rate_hz"] == 10
    assert meta["grid"]["cells"] == 49
    train = load_split(recorded_dataset, "train")
    traj, tracks = train.traj, train.tracks
    assert len(traj) > 200 and traj.shape[1] == 8 + 3 * 49
    # Lanes and lateral positions: on the road, and at the lane centers when not changing lanes.
    lanes = traj[:, 5].astype(int)
    assert set(lanes) <= {0, 1, 2} and len(set(lanes)) == 3
    lat = traj[:, 3]
    assert np.all((lat > ROAD.y_min) & (lat < ROAD.y_max))
    off_center = np.abs(lat - ROAD.lane_center(lanes))
    assert np.mean(off_center < 0.05) > 0.9
    # Speeds from the tracks: positive, plausible for a 25 m/s highway.
    v = np.concatenate(
        [np.diff(tracks.data[2, s : s + n]) / 0.1 for s, n in zip(tracks.start, tracks.length, strict=True)]
    )
    assert v.min() >= 0 and 15 < np.median(v) < 33
    # Anchor rows: in the recorded section, with 3 s of history.
    assert traj[:, 4].min() >= ROAD.warmup
    for row in traj[:50]:
        track = tracks.get(int(row[0]), int(row[1]))
        assert track[0, 0] <= row[2] - 30 and track[0, -1] >= row[2] + 1
    # Maneuver classes: keep dominates, lane changes do happen.
    counts = meta["counts"]
    all_lat = {k: sum(counts[s]["maneuvers"]["lat"][k] for s in counts) for k in ("keep", "left", "right")}
    assert all_lat["keep"] > 0 and all_lat["left"] + all_lat["right"] > 0
    # Grid neighbours are real vehicles of the same frame, and never the target.
    ids = traj[:, 8:]
    assert np.all(ids[:, :] != traj[:, 1:2])
    rows, cols = np.nonzero(ids)
    for r, c in list(zip(rows, cols, strict=True))[:100]:
        nb = tracks.get(int(traj[r, 0]), int(ids[r, c]))
        assert nb is not None and np.any(nb[0] == traj[r, 2])


def test_splits_disjoint_by_vehicle_and_by_entry_time(recorded_dataset):
    splits = {s: load_split(recorded_dataset, s) for s in ("train", "val", "test")}
    own = {s: {tuple(k) for k in d.traj[:, :2].astype(int)} for s, d in splits.items()}
    assert not own["train"] & own["val"] and not own["train"] & own["test"] and not own["val"] & own["test"]
    meta = load_meta(recorded_dataset)
    assert meta["split"]["rule"].startswith("by time")
    for ds_id in (1, 2):  # each flow's vehicles: train entered first, then val, then test
        entry = {
            s: [int(d.tracks.get(ds, v)[0, 0]) for ds, v in own[s] if ds == ds_id] for s, d in splits.items()
        }
        assert max(entry["train"]) <= min(entry["val"]) and max(entry["val"]) <= min(entry["test"])
        rec = meta["split"]["entry_frames"][str(ds_id)]
        assert rec["train"][0] <= min(entry["train"]) and max(entry["test"]) <= rec["test"][1]


def test_same_seed_same_bytes_and_mat_format(tmp_path, recorded_dataset):
    again = tmp_path / "again"
    record(compose_config("record", SHORT_RECORDING + [f"out_dir={again}"]))
    for name in ("TrainSet.npz", "ValSet.npz", "TestSet.npz", "meta.json"):
        assert (again / name).read_bytes() == (recorded_dataset / name).read_bytes(), name
    mat = tmp_path / "mat"
    record(compose_config("record", SHORT_RECORDING + [f"out_dir={mat}", "format=mat"]))
    m = loadmat(mat / "TestSet.mat")
    np.testing.assert_array_equal(m["traj"], load_split(recorded_dataset, "test").traj)
    assert json.loads((mat / "meta.json").read_text())["format"] == "mat"


def test_rerun_replaces_an_old_dataset_whole(tmp_path):
    out = tmp_path / "d"
    record(
        compose_config(
            "record",
            [
                "flows=[light]",
                "duration=10",
                "warmup_time=40",
                "workers=1",
                "progress=false",
                f"out_dir={out}",
            ],
        )
    )
    record(
        compose_config(
            "record",
            [
                "flows=[light]",
                "duration=10",
                "warmup_time=40",
                "workers=1",
                "progress=false",
                f"out_dir={out}",
                "format=mat",
            ],
        )
    )
    assert sorted(p.name for p in out.iterdir()) == ["TestSet.mat", "TrainSet.mat", "ValSet.mat", "meta.json"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folders left


@pytest.mark.parametrize(
    "override, message",
    [
        ("duration=0", "duration must be a positive number"),
        ("duration=-5", "duration must be a positive number"),
        ("duration=inf", "duration must be a positive number"),
        ("duration=0.05", r"duration=0.05 s is shorter than one sample \(30 frames of history"),
        ("duration=1e12", r"duration=1e\+12 s is longer than max_duration=36000 s"),
        ("warmup_time=1e9", r"warmup_time=1e\+09 s is longer than max_duration"),
        ("seed=-1", "seed must be a whole number from 0"),
        ("seed=2147483647", "seed must be a whole number from 0 to 2147483644"),  # 4 flows: seed + 3
        ("warmup_time=nan", "warmup_time must be >= 0 and finite"),
        ("flows=[light,rush]", "unknown flow 'rush'"),
        ("format=csv", "unknown format 'csv'"),
        ("perturbations.rate_per_hour=-1", "perturbations: need rate_per_hour >= 0"),
        ("perturbations.speed_factor=[0.8,0.4]", "perturbations: need"),
    ],
)
def test_bad_input_is_refused_before_sumo_starts(tmp_path, override, message):
    cfg = compose_config("record", [override, f"out_dir={tmp_path / 'x'}"])
    with pytest.raises(ConfigError, match=message):
        parse_job(cfg)


def test_dataclass_defaults_are_the_composed_config():
    """The datagen specs' defaults (what tests and fixtures build) never contradict conf/."""
    cfg = compose_config("record")
    assert Road() == instantiate(cfg.road)
    assert GridSpec() == instantiate(cfg.grid)
    assert LabelSpec() == instantiate(cfg.labels)
    assert SampleSpec() == instantiate(cfg.samples, split=tuple(cfg.samples.split))
    bare = Flow("bare", vehs_per_hour=1.0, vtypes=())
    for name, flow in cfg.flow_defs.items():
        assert (bare.depart_speed, bare.depart_lane) == (flow.depart_speed, flow.depart_lane), name


def test_bad_input_cli_one_line_nonzero_exit_nothing_written(tmp_path):
    out = tmp_path / "never"
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "datagen" / "record.py"),
            "flows=[rush]",
            f"out_dir={out}",
            "progress=false",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode != 0
    assert res.stderr.strip().count("\n") == 0 and "unknown flow 'rush'" in res.stderr
    assert not out.exists()
    # Unwritable out_dir (a file in the way) and a non-dataset folder are refused too.
    (tmp_path / "file").write_text("x")
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "datagen" / "record.py"),
            f"out_dir={tmp_path / 'file'}",
            "progress=false",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode != 0 and "not a directory" in res.stderr
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("keep me")
    cfg = compose_config("record", [f"out_dir={tmp_path / 'busy'}"])
    with pytest.raises(ConfigError, match=r"holds files no dataset writer wrote \(notes.txt\)"):
        parse_job(cfg)
    (tmp_path / "busy" / "notes.txt").unlink()
    (tmp_path / "busy" / "TrainSet.mat").write_text("someone's download")  # split files but no meta.json
    with pytest.raises(ConfigError, match="holds no dataset"):
        parse_job(cfg)
