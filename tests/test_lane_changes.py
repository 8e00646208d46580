"""datagen/lane_changes.py: the recording's lane changes per flow and what they gain."""

from __future__ import annotations

import numpy as np
import pytest
from omegaconf import OmegaConf

from datagen.dataset import DatasetError, Tracks
from datagen.lane_changes import Frames, count, flow_counts
from datagen.road import Road

RATE = 10.0
CFG = OmegaConf.create({"decision_s": 1.0, "lead_range_m": 100.0, "gain_mps": 0.5})


def _track(lanes: list[int], y0: float, v: float, road: Road, frames: int = 100) -> np.ndarray:
    """A vehicle at constant speed ``v`` from ``y0``, in ``lanes[k]`` during the k-th equal part of the frames."""
    t = np.arange(frames, dtype=float)
    part = np.minimum((t * len(lanes) // frames).astype(int), len(lanes) - 1)
    return np.vstack([t, road.lane_center(np.asarray(lanes)[part]), y0 + v * t / RATE])


def test_lane_changes_are_counted_with_the_speed_they_gain():
    road = Road()
    tracks = Tracks.from_dict(
        {
            (1, 1): _track([1, 2], 0.0, 20.0, road),  # left at frame 50, away from a slower leader
            (1, 2): _track([1], 30.0, 15.0, road),  # its leader in the middle lane
            (1, 3): _track([2], 40.0, 25.0, road),  # the target lane's leader, faster
            (1, 4): _track([0], 10.0, 20.0, road),  # lane keeping in the right lane
            (1, 5): _track([2, 1], 600.0, 22.0, road),  # right at frame 50, no one ahead in either lane
            (2, 1): _track([1, 0], 0.0, 20.0, road),  # another flow: not counted in this one
        }
    )
    c = flow_counts(1, "f", tracks, Frames(tracks, RATE), road, RATE, CFG)
    assert (c.left, c.right, c.vehicles) == (1, 1, 5)
    assert c.recorded_s == pytest.approx(10.0) and c.per_1000s == pytest.approx(200.0)
    assert c.per_vehicle == pytest.approx(0.4)
    # the left change gains 25 - 15 m/s and its leader is 5 m/s slower; the right one gains nothing
    assert c.median_gain_mps == pytest.approx(5.0) and c.median_leader_deficit_mps == pytest.approx(5.0)
    assert c.speed_gain_share == 0.5 and c.leader_share == 0.5


def test_a_folder_without_a_recorder_meta_is_one_line(tmp_path):
    from tests import synthetic

    root = synthetic.write_dataset(tmp_path / "d")
    with pytest.raises(DatasetError, match="no recorder meta.json .*datagen/record.py"):
        count(OmegaConf.create({"root": str(root), **CFG}))
