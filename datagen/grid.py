"""The social grid (Deo & Trivedi 2018, convolutional social pooling): one function for the recorder
and for the closed-loop perception.

The grid around a target vehicle has 3 lanes (left, own, right) x ``cells`` longitudinal cells of
``cell_length``; a cell holds the id of the vehicle whose longitudinal offset rounds into it
(0 = empty, never the target itself). Flattened lane-major: cells ``[0, G)`` are the left lane,
``[G, 2G)`` the own lane, ``[2G, 3G)`` the right lane, and within a lane the index grows with the
longitudinal offset (behind -> ahead). This is the layout of the reference NGSIM preprocessing
(13 cells of 15 ft there: ``round((dy + 90) / 15)``); here ``floor(dy / cell_length + 0.5) + G // 2``,
which is the same rounding, with ``|dy| < (G // 2) * cell_length``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    """Social grid geometry (conf/grid/*.yaml); the defaults are the paper's grid, conf/grid/sumo.yaml."""

    cells: int = 49
    """Longitudinal cells per lane (G, odd: the target's cell is the middle one)."""
    cell_length: float = 4.5
    """Cell length in the data's length unit (paper: one vehicle length)."""
    lanes: int = 3
    """Left, own and right lane."""
    left_step: int = 1
    """Lane-id step towards the left: +1 for SUMO (index grows to the left), -1 for NGSIM."""

    def __post_init__(self) -> None:
        if self.cells < 1 or self.cells % 2 == 0 or self.cell_length <= 0 or self.lanes != 3:
            raise ValueError(
                f"grid: need an odd number of cells > 0, cell_length > 0 and 3 lanes, got {self}"
            )
        if self.left_step not in (-1, 1):
            raise ValueError(f"grid: left_step must be +1 or -1, got {self.left_step}")

    @property
    def size(self) -> int:
        return self.lanes * self.cells

    @property
    def half_range(self) -> float:
        """A neighbour is in the grid when its longitudinal offset is strictly inside +-half_range."""
        return (self.cells // 2) * self.cell_length

    def cell_index(self, lane_offset: int, dy: float) -> int:
        """Flat index of the cell at ``lane_offset`` (+1 left, 0 own, -1 right) and offset ``dy``."""
        slot = 1 - lane_offset
        return slot * self.cells + int(np.floor(dy / self.cell_length + 0.5)) + self.cells // 2


def social_grid(
    lane: np.ndarray,
    pos: np.ndarray,
    veh_id: np.ndarray,
    spec: GridSpec,
    targets: np.ndarray | None = None,
    priority: np.ndarray | None = None,
) -> np.ndarray:
    """Social grids of ``targets`` among the vehicles of one frame.

    ``lane``, ``pos`` (longitudinal position) and ``veh_id`` (ids > 0) describe every vehicle of the
    frame; ``targets`` indexes the rows to build grids for (default: all). Returns an int64 array
    ``(len(targets), 3 * cells)`` of neighbour ids. When two vehicles round into one cell, the one
    nearer the cell's center wins (ties: the lower id), so the result does not depend on row order;
    with ``priority`` (one number per vehicle row) the one of higher priority wins instead (the reference
    NGSIM preprocessing writes the cells in file order, so its later row wins).
    """
    lane = np.asarray(lane, dtype=np.int64)
    pos = np.asarray(pos, dtype=np.float64)
    veh_id = np.asarray(veh_id, dtype=np.int64)
    idx = np.arange(len(lane)) if targets is None else np.asarray(targets, dtype=np.int64)
    grid = np.zeros((len(idx), spec.size), dtype=np.int64)
    if len(idx) == 0 or len(lane) < 2:
        return grid
    dl = lane[None, :] - lane[idx, None]  # (n_targets, n)
    dy = pos[None, :] - pos[idx, None]
    slot = np.full(dl.shape, -1, dtype=np.int64)
    slot[dl == spec.left_step] = 0
    slot[dl == 0] = 1
    slot[dl == -spec.left_step] = 2
    scaled = dy / spec.cell_length
    cell = np.floor(scaled + 0.5).astype(np.int64) + spec.cells // 2
    ok = (slot >= 0) & (np.abs(dy) < spec.half_range) & (veh_id[None, :] != veh_id[idx, None])
    rows, cols = np.nonzero(ok)
    if len(rows) == 0:
        return grid
    flat = slot[rows, cols] * spec.cells + cell[rows, cols]
    if priority is None:
        off_center = np.abs(scaled[rows, cols] - np.round(scaled[rows, cols]))
        # Write the farthest-from-center first so that the nearest one is written last and wins.
        order = np.lexsort((-veh_id[cols], -off_center))
    else:
        order = np.argsort(np.asarray(priority)[cols], kind="stable")
    grid[rows[order], flat[order]] = veh_id[cols[order]]
    return grid


TARGETS_PER_PASS = 1 << 16
"""Targets whose candidate neighbours :func:`frame_grids` builds at once (bounds its memory: ~40 candidates
of a few int64 each per target)."""


def frame_grids(
    frame: np.ndarray,
    lane: np.ndarray,
    pos: np.ndarray,
    veh_id: np.ndarray,
    spec: GridSpec,
    targets: np.ndarray,
    progress: bool = False,
    desc: str = "",
) -> np.ndarray:
    """:func:`social_grid` of every row ``targets`` among the rows of its own ``frame``, all frames at
    once, with the row order as ``priority`` (the later row wins a shared cell, as the reference NGSIM
    preprocessing writes the cells): the same grids as calling it frame by frame, without a loop over
    frames. The rows are sorted by (frame, lane, position); each target's neighbours in a lane are the
    rows of that (frame, lane) within reach, found by binary search; the grid's own tests (lane step,
    ``|dy| < half_range``, another vehicle) then run on exactly the offsets :func:`social_grid` computes."""
    from tqdm import tqdm

    frame = np.asarray(frame, dtype=np.int64)
    lane = np.asarray(lane, dtype=np.int64)
    pos = np.asarray(pos, dtype=np.float64)
    veh_id = np.asarray(veh_id, dtype=np.int64)
    targets = np.asarray(targets, dtype=np.int64)
    grid = np.zeros((len(targets), spec.size), dtype=np.int64)
    if len(targets) == 0 or len(frame) < 2:
        return grid
    code = lane - lane.min() + 1  # >= 1, so that code - 1 and code + 1 stay inside one frame's span
    span = int(code.max()) + 2
    group = (frame - frame.min()) * span + code
    p0 = float(pos.min())
    reach = spec.half_range + 1.0  # a superset of the strict test below, whatever the rounding of key
    width = float(pos.max()) - p0 + 2 * reach + 1.0
    order = np.lexsort((pos, group))
    key = group[order] * width + (pos[order] - p0)
    steps = ((0, spec.left_step), (1, 0), (2, -spec.left_step))  # (slot, lane offset): left, own, right
    chunks = range(0, len(targets), TARGETS_PER_PASS)
    for c0 in tqdm(chunks, desc=desc, unit="pass", disable=not progress, leave=True, mininterval=0.5):
        t = targets[c0 : c0 + TARGETS_PER_PASS]
        local, flat, src = [], [], []
        for slot, step in steps:
            kq = (group[t] + step) * width + (pos[t] - p0)
            lo = np.searchsorted(key, kq - reach, side="left")
            count = np.searchsorted(key, kq + reach, side="right") - lo
            ti = np.repeat(np.arange(len(t)), count)
            first = np.repeat(np.cumsum(count) - count, count)
            j = order[np.repeat(lo, count) + np.arange(len(ti)) - first]
            i = t[ti]
            dy = pos[j] - pos[i]
            ok = (
                (frame[j] == frame[i])
                & (lane[j] - lane[i] == step)
                & (np.abs(dy) < spec.half_range)
                & (veh_id[j] != veh_id[i])
            )
            ti, j, dy = ti[ok], j[ok], dy[ok]
            cell = np.floor(dy / spec.cell_length + 0.5).astype(np.int64) + spec.cells // 2
            local.append(ti)
            flat.append(slot * spec.cells + cell)
            src.append(j)
        ti, fl, j = np.concatenate(local), np.concatenate(flat), np.concatenate(src)
        if len(ti) == 0:
            continue
        # the later row (the larger index) wins a cell shared by several neighbours
        cellkey = ti * spec.size + fl
        by = np.lexsort((j, cellkey))
        last = np.r_[cellkey[by][1:] != cellkey[by][:-1], True]
        win = by[last]
        grid[c0 + ti[win], fl[win]] = veh_id[j[win]]
    return grid
