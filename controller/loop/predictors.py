"""Trajectory predictors for the closed loop (paper, Future State Prediction): one interface, two models.

``Predictor.predict(scene, targets) -> PredictionResult``: from the perceived state (:class:`PerceivedScene`:
the last ``history`` frames plus the current one of every vehicle within the perception range, in the
recorder's coordinates), the positions of the ``targets`` over the next ``horizon`` frames (0.1 s apart).

- :class:`FrozenTimePredictor`: constant velocity (the paper's baseline), :func:`cslstm.baselines.frozen_time`,
  the one implementation, which ``cslstm/evaluate.py`` scores on the test split.
- :class:`CSLSTMPredictor`: the TorchScript CS-LSTM that ``cslstm/train.py`` exports, fed exactly as in
  training: the social grid from :func:`datagen.grid.social_grid` (as the recorder builds it), histories
  at the sidecar's points (:func:`cslstm.model.history_offsets` of its ``t_h``, ``d_s``, ``last_step``)
  relative to each target, NaN where a vehicle was not yet observed (the model pads them, as in training),
  all targets in one batched call, the most likely maneuver's mean (what the paper's MPC uses), linearly
  interpolated back to 0.1 s, units and the lateral axis converted per the sidecar. A vehicle observed for
  fewer than the sidecar's ``min_history`` frames is dropped as a neighbour (as in training) and, as a
  target, gets frozen time instead, as does a target whose prediction is not finite; both are counted in
  ``fallbacks``.

Config: ``conf/predictor/{frozen_time,cslstm}.yaml`` (``_target_``: ``hydra.utils.instantiate``).
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controller.loop.scene import PerceivedScene
from cslstm.baselines import frozen_time
from datagen.dataset import UNIT_TO_M
from datagen.grid import GridSpec, social_grid


@dataclass
class PredictionResult:
    """``positions (k, horizon, 2)``: absolute ``[localX, localY]`` at now + 0.1 s .. now + horizon x 0.1 s
    of the k targets (in the order asked); ``fallbacks``: how many of them got frozen time instead.

    Only from a predictor with ``keep_modes`` that has maneuver modes (the CS-LSTM; for drawing them):
    ``modes (k, K, P, 2)`` the mean of each of the K maneuver modes at the model's own P output points
    (absolute, NaN for a target that got frozen time) and ``mode_probs (k, K)`` their probabilities;
    ``positions`` is then the most likely mode, as without ``keep_modes``."""

    positions: np.ndarray
    fallbacks: int = 0
    fallback_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    modes: np.ndarray | None = None
    mode_probs: np.ndarray | None = None


class Predictor(ABC):
    """Positions of the asked-for vehicles over the next ``horizon`` frames of ``dt`` seconds."""

    name = "predictor"
    horizon: int  # frames predicted
    dt: float  # s between frames
    keep_modes: bool = False
    """Also return every maneuver mode (:class:`PredictionResult` ``modes``) where the model has them: set
    by whoever draws them (sumo-gui), off in the evaluation."""

    @abstractmethod
    def predict(self, scene: PerceivedScene, targets: Sequence[int] | np.ndarray) -> PredictionResult: ...


class FrozenTimePredictor(Predictor):
    """Constant velocity (paper: "frozen time")."""

    name = "frozen_time"

    def __init__(self, horizon: int, velocity_frames: int, frame_rate_hz: float) -> None:
        self.horizon = int(horizon)
        self.velocity_frames = int(velocity_frames)
        self.dt = 1.0 / float(frame_rate_hz)

    def predict(self, scene: PerceivedScene, targets) -> PredictionResult:
        rows = scene.rows(targets)
        pos = frozen_time(scene.history[rows], self.horizon, self.velocity_frames)
        return PredictionResult(pos, 0, np.zeros(len(rows), dtype=bool))


class CSLSTMPredictor(Predictor):
    """CS-LSTM from an exported TorchScript file + sidecar (``cslstm/train.py``). Refuses, at construction,
    a missing/corrupt checkpoint or a sidecar whose grid, frames or units do not match this predictor
    (``cslstm.export.CheckpointError``, a ``ValueError`` naming the file).

    ``grid``: the perception's social grid in the scene's units and lane-id convention
    (conf/grid/sumo.yaml); ``history``/``horizon``: frames of input (+ now) / output; ``units``: the
    scene's length unit; ``velocity_frames``: of the frozen-time fallback; ``num_threads``: torch's
    intra-op threads for the call (null: leave torch's setting alone)."""

    name = "cslstm"

    def __init__(
        self,
        checkpoint: str | os.PathLike,
        grid: GridSpec,
        history: int,
        horizon: int,
        frame_rate_hz: float,
        units: str,
        velocity_frames: int,
        num_threads: int | None,
    ) -> None:
        import torch

        from cslstm.export import CheckpointError, load
        from cslstm.model import history_offsets

        self.grid = grid
        self.history = int(history)
        self.horizon = int(horizon)
        self.dt = 1.0 / float(frame_rate_hz)
        self.velocity_frames = int(velocity_frames)
        self.path = Path(checkpoint)
        self.model, self.meta = load(self.path)
        m = self.meta
        where = f"checkpoint '{self.path}'"
        model_units = m["units"].get("length")
        if units not in UNIT_TO_M:
            raise CheckpointError(f"predictor units '{units}' unknown (known: {sorted(UNIT_TO_M)})")
        if model_units not in UNIT_TO_M:
            raise CheckpointError(
                f"{where} works in unknown length units '{model_units}' (known: {sorted(UNIT_TO_M)})"
            )
        self.scale = UNIT_TO_M[units] / UNIT_TO_M[model_units]  # scene units -> model units
        g = m["grid"]
        cell_m = float(g["cell_length"]) * UNIT_TO_M[model_units]
        want_m = float(self.grid.cell_length) * UNIT_TO_M[units]
        if (
            int(g["cells"]) != self.grid.cells
            or int(g["lanes"]) != self.grid.lanes
            or abs(cell_m - want_m) > 1e-6 * max(1.0, want_m)
        ):
            raise CheckpointError(
                f"{where} was trained on a {g['lanes']} x {g['cells']} grid of {g['cell_length']} "
                f"{model_units}, the predictor's grid is {self.grid.lanes} x {self.grid.cells} of "
                f"{self.grid.cell_length} {units}"
            )
        if int(m["t_h"]) != self.history:
            raise CheckpointError(
                f"{where} takes t_h={m['t_h']} history frames, the predictor gives {self.history}"
            )
        if int(m["t_f"]) < self.horizon:
            raise CheckpointError(
                f"{where} predicts t_f={m['t_f']} frames, the predictor needs {self.horizon}"
            )
        if abs(float(m["frame_rate_hz"]) - float(frame_rate_hz)) > 1e-6:
            raise CheckpointError(
                f"{where} was trained at {m['frame_rate_hz']} Hz, the predictor runs at {frame_rate_hz} Hz"
            )
        self.d_s = int(m["d_s"])
        # Sidecars without these keys predate them: the reference's layout and full histories only.
        self.last_step = int(m.get("last_step", self.d_s))
        self.min_history = int(m.get("min_history", m["t_h"]))
        # The model's lateral axis grows towards its lane-id "left" direction (SUMO +1: left positive;
        # NGSIM -1: localX and lane ids grow to the right), the scene's likewise.
        self.lat_sign = float(int(g.get("left_step", 1)) * self.grid.left_step)
        self.hist_idx = self.history + np.array(history_offsets(self.history, self.d_s, self.last_step))
        self.num_threads = num_threads
        self._torch = torch
        # Interpolation from the model's points (frames 0, d_s, 2 d_s, ...) to every frame 1..horizon.
        k = np.arange(1, self.horizon + 1) / self.d_s
        self._lo = np.floor(k).astype(np.int64)
        self._hi = np.minimum(self._lo + 1, int(m["t_f"]) // self.d_s)
        self._frac = (k - self._lo)[None, :, None]

    # ------------------------------------------------------------------------------------ inputs
    def observed_frames(self, h: np.ndarray) -> np.ndarray:
        """Frames before now each history ``h (n, history + 1, 2)`` has observed without a gap (-1: not
        observed now)."""
        seen = np.all(np.isfinite(h), axis=2)[:, ::-1]  # now first
        return np.where(seen[:, 0], np.argmin(np.c_[seen, np.zeros(len(h), bool)], axis=1) - 1, -1)

    def inputs(self, scene: PerceivedScene, rows: np.ndarray):
        """Model inputs for the targets at ``rows`` (each observed for at least ``min_history`` frames):
        ``hist (T', B, 2)``, ``nbrs (T', N, 2)``, ``nbr_batch (N,)``, ``nbr_cell (N,)`` as float32/int64 torch
        tensors, NaN at the history points of a vehicle before it was observed."""
        torch = self._torch
        h = scene.history[:, -(self.history + 1) :]
        frames = self.observed_frames(h)
        now_ok = frames >= 0
        full = frames >= self.min_history
        present = np.flatnonzero(now_ok)
        where = np.full(len(scene), -1, dtype=np.int64)
        where[present] = np.arange(len(present))
        grid = social_grid(scene.lane[present], h[present, -1, 1], scene.ids[present], self.grid, where[rows])
        b, cell = np.nonzero(grid)
        nid = grid[b, cell]
        order = np.argsort(scene.ids)
        nrow = order[np.searchsorted(scene.ids[order], nid)] if len(nid) else np.zeros(0, dtype=np.int64)
        keep = full[nrow]  # a neighbour observed for less than min_history frames is dropped, as in training
        b, cell, nrow = b[keep], cell[keep], nrow[keep]
        sub = h[:, self.hist_idx].copy()  # (n, T', 2)
        sub[(self.history - self.hist_idx)[None, :] > frames[:, None]] = np.nan  # before a gap: unobserved
        ref = h[rows, -1]  # (B, 2)
        hist = (sub[rows] - ref[:, None, :]) * self.scale
        nbrs = (sub[nrow] - ref[b][:, None, :]) * self.scale
        hist[..., 0] *= self.lat_sign
        nbrs[..., 0] *= self.lat_sign
        f32 = np.float32
        return (
            torch.from_numpy(np.ascontiguousarray(hist.transpose(1, 0, 2), dtype=f32)),
            torch.from_numpy(np.ascontiguousarray(nbrs.transpose(1, 0, 2), dtype=f32)),
            torch.from_numpy(b.astype(np.int64)),
            torch.from_numpy(cell.astype(np.int64)),
        )

    def predict(self, scene: PerceivedScene, targets) -> PredictionResult:
        rows = scene.rows(targets)
        if scene.history.shape[1] < self.history + 1:
            raise ValueError(
                f"scene history has {scene.history.shape[1]} frames, the predictor needs {self.history + 1}"
            )
        out = frozen_time(scene.history[rows], self.horizon, self.velocity_frames)
        h = scene.history[rows, -(self.history + 1) :]
        usable = self.observed_frames(h) >= self.min_history
        fallback = ~usable
        use = np.flatnonzero(usable)
        modes = probs = None
        if len(use):
            if self.keep_modes:  # one call decodes every mode; the most likely one drives, as below
                all_rel, all_p = self.model_modes(scene, rows[use])  # (B, K, T_f', 2), (B, K)
                rel = all_rel[np.arange(len(use)), np.argmax(all_p, axis=1)]
                modes = np.full((len(rows), *all_rel.shape[1:]), np.nan)
                probs = np.full((len(rows), all_p.shape[1]), np.nan)
                modes[use] = h[use, -1][:, None, None, :] + all_rel
                probs[use] = all_p
            else:
                rel = self.model_means(scene, rows[use])  # (B, T_f', 2) scene units, relative
            pts = np.concatenate([np.zeros((len(use), 1, 2)), rel], axis=1)
            interp = pts[:, self._lo] * (1.0 - self._frac) + pts[:, self._hi] * self._frac
            pred = h[use, -1][:, None, :] + interp
            ok = np.all(np.isfinite(pred), axis=(1, 2))
            out[use[ok]] = pred[ok]
            fallback[use[~ok]] = True
        return PredictionResult(out, int(fallback.sum()), fallback, modes, probs)

    def _run(self, method, inputs):
        """``method(*inputs)`` under inference mode with the configured torch threads."""
        torch = self._torch
        prev = torch.get_num_threads()
        if self.num_threads:
            torch.set_num_threads(int(self.num_threads))
        try:
            with torch.inference_mode():
                return method(*inputs)
        finally:
            if self.num_threads:
                torch.set_num_threads(prev)

    def _to_scene(self, mu) -> np.ndarray:
        """Model means ``(..., 2)`` (torch, model units and lateral axis) -> scene units and axis."""
        mu = mu.double().numpy() / self.scale
        mu[..., 0] *= self.lat_sign
        return mu

    def model_means(self, scene: PerceivedScene, rows: np.ndarray) -> np.ndarray:
        """The most likely maneuver's mean future ``(B, T_f', 2)`` relative to each target, in scene units."""
        fut, _, _ = self._run(self.model, self.inputs(scene, rows))
        return self._to_scene(fut[:, :, 0:2]).transpose(1, 0, 2)

    def model_modes(self, scene: PerceivedScene, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every maneuver mode's mean future ``(B, K, T_f', 2)`` relative to each target, in scene units,
        and the modes' probabilities ``(B, K)`` (the export's ``predict_modes``; mode = lon x 3 + lat)."""
        modes, lat_p, lon_p = self._run(self.model.predict_modes, self.inputs(scene, rows))
        mu = self._to_scene(modes[..., 0:2]).transpose(2, 0, 1, 3)  # (K, T', B, 2) -> (B, K, T', 2)
        probs = lon_p.double().numpy()[:, :, None] * lat_p.double().numpy()[:, None, :]  # (B, lon, lat)
        return mu, probs.reshape(len(rows), -1)
