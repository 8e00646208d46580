"""The perceived scene: what the ego knows of the vehicles around it at one step.

The perception builds it (:meth:`controller.loop.perception.Perception.scene`) and the predictors take
it (:mod:`controller.loop.predictors`); it can also be cut from a recorded split
(:meth:`PerceivedScene.from_split`), so predictors are tested on recorded traffic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class PerceivedScene:
    """What the ego perceives at one step (SUMO coordinates, metres).

    ``ids (n,)`` vehicle ids > 0 (unique; include the ego itself: it is a neighbour of the vehicles
    around it). ``lane (n,)`` lane index as the recorder computes it, ``datagen.road.Road.lane_of`` of
    the current lateral position (0 = rightmost; :meth:`from_histories` does this). ``history (n, T, 2)``
    ``[localX (lateral y, left positive), localY (longitudinal x, front bumper)]``, oldest first, the
    last row is now, 0.1 s apart, NaN where the vehicle was not observed (``T = 31``: 30 frames + now).
    ``lengths (n,)`` vehicle lengths in m (for gaps; the predictors do not use them), optional.
    """

    ids: np.ndarray
    lane: np.ndarray
    history: np.ndarray
    lengths: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        self.lane = np.asarray(self.lane, dtype=np.int64).reshape(-1)
        self.history = np.asarray(self.history, dtype=np.float64)
        n = len(self.ids)
        if (
            self.history.ndim != 3
            or self.history.shape[0] != n
            or self.history.shape[2] != 2
            or len(self.lane) != n
        ):
            raise ValueError(
                f"PerceivedScene: need ids (n,), lane (n,), history (n, T, 2); got {self.ids.shape}, "
                f"{self.lane.shape}, {self.history.shape}"
            )
        if n and (self.ids.min() <= 0 or len(np.unique(self.ids)) != n):
            raise ValueError("PerceivedScene: ids must be unique and > 0")
        if self.lengths is not None:
            self.lengths = np.asarray(self.lengths, dtype=np.float64).reshape(-1)
            if len(self.lengths) != n:
                raise ValueError(f"PerceivedScene: lengths has {len(self.lengths)} entries for {n} vehicles")

    @classmethod
    def from_histories(cls, ids, history, road, lengths=None) -> PerceivedScene:
        """A scene whose lanes are ``road.lane_of(current lateral position)``, as the recorder's grids use."""
        history = np.asarray(history, dtype=np.float64)
        y = history[:, -1, 0]
        lane = np.where(np.isfinite(y), road.lane_of(np.nan_to_num(y)), -1)
        return cls(ids, np.atleast_1d(lane), history, lengths)

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def from_split(cls, split, ds_id: int, frame: int, road, history: int = 30) -> PerceivedScene:
        """The scene a perception would see at ``frame`` of dataset ``ds_id`` of a recorded split
        (``datagen.dataset.SplitData``): every track observed then, with frames ``frame - history .. frame``
        (NaN where a track has none). For tests and benchmarks on recorded traffic."""
        tr = split.tracks
        ids, hists = [], []
        for k in np.flatnonzero(tr.keys[:, 0] == ds_id):
            data = tr.data[:, tr.start[k] : tr.start[k] + tr.length[k]]
            f = data[0].astype(np.int64)
            if not f[0] <= frame <= f[-1]:
                continue
            want = np.arange(frame - history, frame + 1)
            have = np.isin(want, f)
            h = np.full((history + 1, 2), np.nan)
            h[have] = data[1:3, np.searchsorted(f, want[have])].T
            ids.append(int(tr.keys[k, 1]))
            hists.append(h)
        hist = np.stack(hists) if hists else np.zeros((0, history + 1, 2))
        return cls.from_histories(np.array(ids, dtype=np.int64), hist, road)

    def rows(self, targets) -> np.ndarray:
        """Row of each target id; ``ValueError`` for an id that is not in the scene or not observed now."""
        targets = np.asarray(targets, dtype=np.int64).reshape(-1)
        order = np.argsort(self.ids)
        pos = np.clip(np.searchsorted(self.ids[order], targets), 0, max(len(self.ids) - 1, 0))
        if len(self.ids) == 0 and len(targets):
            raise ValueError(f"targets {targets.tolist()} are not in the (empty) scene")
        rows = order[pos] if len(targets) else np.zeros(0, dtype=np.int64)
        bad = targets[self.ids[rows] != targets] if len(targets) else targets
        if len(bad):
            raise ValueError(f"targets {bad.tolist()} are not in the scene")
        unseen = targets[~np.all(np.isfinite(self.history[rows, -1]), axis=1)]
        if len(unseen):
            raise ValueError(f"targets {unseen.tolist()} are not observed now (NaN current position)")
        return rows
