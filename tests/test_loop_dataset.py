"""The closed loop's dataset export (``dataset_out``): perceived tracks through datagen's table builder and
writer, read back by cslstm/data.py; a hand-placed scene checked row by row."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import compose_config

from controller.experiment.dataset import perceived_path, write_loop_dataset
from controller.loop.recording import PerceivedTracks
from cslstm.data import check_meta, load_batches
from datagen.dataset import load_split

FIRST = 1000  # SUMO step of the first perceived frame


def hand_placed_tracks() -> PerceivedTracks:
    """10 s at 10 Hz: the ego (lane 1) at 27 m/s; A ahead of it in its lane at 25 m/s; B in the left lane,
    perceived from frame 1020 on; C 200 m ahead (tracked, never within the 110 m perception range); D in
    the right lane, lost for frames 1041..1049 (two tracks)."""
    tracks = PerceivedTracks()
    for k in range(100):
        t = k / 10.0
        pos = {
            1: np.array([-4.8, 600.0 + 27.0 * t]),  # ego, perception id 1
            2: np.array([-4.8, 620.0 + 25.0 * t]),  # A
            4: np.array([-8.0, 800.0 + 25.0 * t]),  # C
        }
        if k >= 20:
            pos[3] = np.array([-1.6, 590.0 + 24.0 * t])  # B
        if not 41 <= k <= 49:
            pos[5] = np.array([-8.0, 700.0 + 25.0 * t])  # D
        tracks.add(FIRST + k, 1, dict(sorted(pos.items(), key=lambda kv: -kv[0])))  # any order
    return tracks


def test_loop_export_round_trips_a_hand_checked_row(tmp_path):
    out, ds_dir = tmp_path / "ev", tmp_path / "loop"
    saved = hand_placed_tracks().save(perceived_path(out, "dense", 3001, "cslstm"))
    back = PerceivedTracks.load(saved)
    assert back.ego_vid == 1 and len(back) == len(hand_placed_tracks())
    cfg = compose_config("evaluate", [f"out_dir={out}", f"dataset_out={ds_dir}"])
    meta = write_loop_dataset(cfg)
    assert meta["datasets"] == [{"dsId": 1, "episode": "dense_s3001_cslstm", "vehicles": 6, "rows": 22}]
    assert meta["split"]["rule"].startswith("by time") and meta["units"]["length"] == "m"
    # vehicles 1..6: ego, A, B, C, D (frames 1000..1040), D again (1050..1099); in order of entry
    # ego, A, C, D are train (round(0.7 x 6) = 4), B val, the second D test
    assert meta["split"]["entry_frames"]["1"] == {
        "train": [1000, 1000],
        "val": [1020, 1020],
        "test": [1050, 1050],
    }
    train, val, test = (load_split(ds_dir, s) for s in ("train", "val", "test"))
    rows = {(int(r[1]), int(r[2])) for r in train.traj}
    # anchors every 10 frames with 3 s of history and a future, within 110 m of the ego; C never
    assert rows == {(1, f) for f in range(1030, 1100, 10)} | {(2, f) for f in range(1030, 1100, 10)} | {
        (5, 1030)
    }
    assert {(int(r[1]), int(r[2])) for r in val.traj} == {(3, f) for f in range(1050, 1100, 10)}
    assert {(int(r[1]), int(r[2])) for r in test.traj} == {(6, 1080), (6, 1090)}
    # A at frame 1050, by hand: lane 1, x = 620 + 25 x 5 s; keeps its lane and speed; the ego 10 m behind
    # in its own lane (cell 49 + floor(-10 / 4.5 + 0.5) + 24 = 71), B 35 m behind in the left lane (cell
    # floor(-35 / 4.5 + 0.5) + 24 = 16), the second D 80 m ahead in the right lane (98 + 42 = 140)
    row = train.traj[(train.traj[:, 1] == 2) & (train.traj[:, 2] == 1050)][0]
    np.testing.assert_allclose(row[:8], [1, 2, 1050, -4.8, 745.0, 1, 1, 1])
    grid = row[8:].astype(int)
    assert {int(c): int(grid[c]) for c in np.flatnonzero(grid)} == {71: 1, 16: 3, 140: 6}
    # the tracks: each split holds its targets' and every named neighbour's
    assert train.tracks.get(1, 3) is not None and train.tracks.get(1, 6) is not None
    np.testing.assert_allclose(train.tracks.get(1, 2)[2, 50], 745.0)
    # read back by the predictor's data module: the same sample the closed loop's predictor would build
    data_cfg = compose_config("train", [f"data.root={ds_dir}", "data.partial_share=0"]).data
    assert check_meta(str(ds_dir), data_cfg)["digest"] == meta["digest"]
    ds = load_batches(data_cfg, "train")
    i = int(np.flatnonzero((ds.traj[ds.index.rows, 1] == 2) & (ds.traj[ds.index.rows, 2] == 1050))[0])
    b = ds[np.array([i])]
    back_frames = -ds.win.hist_offsets
    torch.testing.assert_close(b["hist"][:, 0, 1], torch.tensor(-2.5 * back_frames, dtype=torch.float32))
    torch.testing.assert_close(b["fut"][:24, 0, 1], torch.arange(1, 25, dtype=torch.float32) * 5.0)
    assert b["fut_mask"][:, 0].tolist() == [1.0] * 24 + [0.0]  # frames 1052 .. 1098 (the track ends at 1099)
    # the second D appeared at 1050: too short a history to be a neighbour (min_history frames)
    assert sorted(b["nbr_cell"].tolist()) == [16, 71]
    by_cell = {int(c): k for k, c in enumerate(b["nbr_cell"])}
    torch.testing.assert_close(b["nbrs"][-1, by_cell[71]], torch.tensor([0.0, -10.0]))
    torch.testing.assert_close(b["nbrs"][-1, by_cell[16]], torch.tensor([3.2, -35.0]))


def test_dataset_out_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    from controller.experiment.config import EvaluationError, check_dataset_out

    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    cfg = compose_config("evaluate", [f"dataset_out={busy}"])
    refused = r"dataset_out '.*busy' holds files no dataset writer wrote \(notes.txt\)"
    with pytest.raises(EvaluationError, match=refused):
        check_dataset_out(cfg)
    check_dataset_out(compose_config("evaluate", [f"dataset_out={tmp_path / 'new'}"]))
    check_dataset_out(compose_config("evaluate"))  # unset: nothing to check
    assert json.loads(json.dumps(compose_config("evaluate").dataset_out)) is None
