import numpy as np
import pytest

from datagen.grid import GridSpec, frame_grids, social_grid

SUMO = GridSpec(cells=49, cell_length=4.5, left_step=1)
NGSIM = GridSpec(cells=13, cell_length=15.0, left_step=-1)


def test_neighbour_12m_ahead_in_left_lane_lands_in_the_right_cell():
    # Target in SUMO lane 1 at x = 500; neighbour in lane 2 (its left) at x = 512.
    grid = social_grid(
        np.array([1, 2]), np.array([500.0, 512.0]), np.array([7, 9]), SUMO, targets=np.array([0])
    )
    # 12 / 4.5 = 2.67 rounds to 3 cells ahead of the center cell 24, in the left-lane block [0, 49).
    assert grid.shape == (1, 147)
    assert grid[0, 24 + 3] == 9
    assert np.count_nonzero(grid) == 1
    assert SUMO.cell_index(+1, 12.0) == 27


def test_lane_blocks_own_and_right_and_self_excluded():
    lane = np.array([1, 1, 0, 1])
    pos = np.array([100.0, 90.0, 100.0, 100.0 + 200])  # behind in own lane, level in right lane, out of range
    ids = np.array([1, 2, 3, 4])
    g = social_grid(lane, pos, ids, SUMO, targets=np.array([0]))[0]
    assert g[49 + 24 - 2] == 2  # own lane, 10 m behind -> -2.2 cells -> -2
    assert g[98 + 24] == 3  # right lane, level
    assert 1 not in g  # never the vehicle itself
    assert 4 not in g  # 200 m ahead is outside +-108 m
    assert np.count_nonzero(g) == 2


def test_ngsim_orientation_matches_reference_preprocessing():
    # NGSIM lane ids grow to the right: lane 2 is left of lane 3. Reference: gridInd = 1 + round((y + 90) / 15).
    lane = np.array([3, 2, 4])
    pos = np.array([1000.0, 1000.0 + 31.0, 1000.0 - 44.0])
    g = social_grid(lane, pos, np.array([5, 6, 8]), NGSIM, targets=np.array([0]))[0]
    ref_left = int(np.floor((31.0 + 90) / 15 + 0.5))  # 0-based
    ref_right = 26 + int(np.floor((-44.0 + 90) / 15 + 0.5))
    assert g[ref_left] == 6
    assert g[ref_right] == 8
    assert NGSIM.half_range == 90.0


def test_nearest_to_cell_center_wins_regardless_of_order():
    lane = np.array([1, 1, 1])
    pos = np.array(
        [0.0, 9.0, 10.0]
    )  # both round into cell +2; 9.0 (2.0 cells) is nearer the center than 10.0 (2.22)
    a = social_grid(lane, pos, np.array([1, 2, 3]), SUMO, targets=np.array([0]))
    b = social_grid(lane[[0, 2, 1]], pos[[0, 2, 1]], np.array([1, 3, 2]), SUMO, targets=np.array([0]))
    assert a[0, 49 + 26] == 2 and b[0, 49 + 26] == 2


def test_bad_spec_is_refused():
    with pytest.raises(ValueError):
        GridSpec(cells=48)


@pytest.mark.parametrize("left_step", [-1, 1])
def test_frame_grids_equal_social_grid_frame_by_frame_with_the_later_row_winning(left_step, monkeypatch):
    # Many frames and lanes, offsets on the cells' edges and exactly at +-half_range, a vehicle with two
    # rows in one frame, shared cells; several passes of targets.
    import datagen.grid as grid

    monkeypatch.setattr(grid, "TARGETS_PER_PASS", 997)
    spec = GridSpec(13, 15.0, 3, left_step)
    rng = np.random.default_rng(3)
    n = 6000
    frame = rng.integers(0, 60, n)
    lane = rng.integers(1, 9, n)
    on_edge = rng.random(n) < 0.4
    pos = np.where(on_edge, 7.5 * rng.integers(0, 60, n), np.round(rng.uniform(0, 450, n), 1))
    pos[:6] = [100.0, 190.0, 10.0, 100.0, 189.9, 100.0]  # +90 (out), -90 (out), 89.9 (in), repeats
    frame[:6], lane[:6] = 5, [2, 2, 2, 3, 2, 2]
    veh = rng.integers(1, 400, n)
    veh[5] = veh[0]  # vehicle of row 0 again in its frame: never its own neighbour
    targets = np.flatnonzero(rng.random(n) < 0.6)
    got = frame_grids(frame, lane, pos, veh, spec, targets)
    expected = np.zeros_like(got)
    at = np.full(n, -1)
    at[targets] = np.arange(len(targets))
    for f in np.unique(frame):
        members = np.flatnonzero(frame == f)
        t = np.flatnonzero(at[members] >= 0)
        expected[at[members[t]]] = social_grid(
            lane[members], pos[members], veh[members], spec, t, priority=members
        )
    np.testing.assert_array_equal(got, expected)
    assert (got > 0).sum() > 10 * len(targets)


def test_frame_grids_of_vehicles_without_neighbours_are_empty():
    spec = GridSpec(13, 15.0, 3, -1)
    # alone in their frames, or 200 ft apart, or 3 lanes away
    g = frame_grids(
        [1, 2, 3, 3, 4, 4],
        [2, 2, 2, 2, 1, 4],
        [0.0, 5.0, 0.0, 200.0, 10.0, 10.0],
        [1, 2, 3, 4, 5, 6],
        spec,
        range(6),
    )
    assert g.shape == (6, 39) and not g.any()
