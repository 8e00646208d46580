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
  all targets in one batched call, the most likely maneuver's mean (what the paper's MPC uses) and its
  Gaussian spread (with ``keep_modes``: every maneuver mode's, for the lane envelopes' ``use=weighted`` /
  ``modes``), linearly interpolated back to 0.1 s, units and the lateral axis converted per the sidecar.
  Each predictor carries its validation RMSE per step (``rmse``, the sidecar's ``calibration``) for the
  lane envelopes' margins (:mod:`controller.loop.lanes`). A vehicle observed for
  fewer than the sidecar's ``min_history`` frames is dropped as a neighbour (as in training) and, as a
  target, gets frozen time instead, as does a target whose prediction is not finite; both are counted in
  ``fallbacks``.

Config: ``conf/predictor/{frozen_time,cslstm}.yaml`` (``_target_``: ``hydra.utils.instantiate``). Your own:
a subclass of :class:`Predictor`, also from a file outside the package (``plugins``; the worked example
``examples/constant_acceleration.py``, ``python controller/evaluate.py predictor=constant_acceleration``).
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

    ``sigma (k, horizon, 2)``: the Gaussian spread ``[sigma_lat, sigma_lon]`` of ``positions`` where the
    model has one (the CS-LSTM; NaN for a target that got frozen time), else None.

    Only from a predictor with ``keep_modes`` that has maneuver modes (the CS-LSTM): ``modes (k, K, P, 2)``
    the mean of each of the K maneuver modes at the model's own P output points (absolute, NaN for a
    target that got frozen time; for drawing them), ``mode_probs (k, K)`` their probabilities, and
    ``mode_positions``, ``mode_sigma (k, K, horizon, 2)`` the modes' means and spreads at every frame (for
    the lane envelopes, :mod:`controller.loop.lanes`); ``positions`` is then the most likely mode, as
    without ``keep_modes``."""

    positions: np.ndarray
    fallbacks: int = 0
    fallback_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    modes: np.ndarray | None = None
    mode_probs: np.ndarray | None = None
    sigma: np.ndarray | None = None
    mode_positions: np.ndarray | None = None
    mode_sigma: np.ndarray | None = None


class Predictor(ABC):
    """Positions of the asked-for vehicles over the next ``horizon`` frames of ``dt`` seconds."""

    name = "predictor"
    horizon: int  # frames predicted
    dt: float  # s between frames
    keep_modes: bool = False
    """Also return every maneuver mode (:class:`PredictionResult` ``modes``) where the model has them: set
    by whoever draws them (sumo-gui) and by a driver that enters the modes into its lane envelopes
    (``prediction.use`` weighted or modes)."""
    rmse: np.ndarray | None = None
    """``(horizon, 2)`` validation RMSE ``[lateral, longitudinal]`` (m) at frames 1..horizon of this
    predictor (the sidecar's ``calibration``, :mod:`cslstm.calibrate`), or None where none is stored."""
    fallback_rmse: np.ndarray | None = None
    """The same for the targets that get frozen time instead (the CS-LSTM's fallback), or None."""

    @abstractmethod
    def predict(self, scene: PerceivedScene, targets: Sequence[int] | np.ndarray) -> PredictionResult: ...

    def calibrated(self) -> tuple[np.ndarray, np.ndarray]:
        """``(rmse, fallback_rmse)`` for ``prediction.margin=rmse`` (and ``sigma``'s fallback); a one-line
        ``ValueError`` saying how to store them where the sidecar has none."""
        if self.rmse is None or self.fallback_rmse is None:
            raise ValueError(
                f"predictor {self.name}: no validation RMSE per step stored in the checkpoint's sidecar; "
                "store it with python cslstm/calibrate.py checkpoint=..."
            )
        return self.rmse, self.fallback_rmse


class FrozenTimePredictor(Predictor):
    """Constant velocity (paper: "frozen time")."""

    name = "frozen_time"

    def __init__(
        self,
        horizon: int,
        velocity_frames: int,
        frame_rate_hz: float,
        calibration: str | os.PathLike | None = None,
        sha256: str | None = None,
    ) -> None:
        """``calibration``: a CS-LSTM export whose sidecar holds frozen time's validation RMSE per step
        (:mod:`cslstm.calibrate`: measured on the same validation split as the CS-LSTM's), or None;
        ``sha256``: its bytes a run recorded (others are refused), or None."""
        self.horizon = int(horizon)
        self.velocity_frames = int(velocity_frames)
        self.dt = 1.0 / float(frame_rate_hz)
        self.calibration = calibration
        self.sha256 = sha256

    def calibrated(self) -> tuple[np.ndarray, np.ndarray]:
        """Frozen time's own validation RMSE, read from ``calibration`` on first use (so that a run
        without margins never needs the file)."""
        if self.rmse is None and self.calibration is not None:
            from cslstm.calibrate import stored_rmse
            from cslstm.export import read_embedded

            self.rmse = self.fallback_rmse = stored_rmse(
                read_embedded(self.calibration, self.sha256), self.name, self.horizon
            )
        return super().calibrated()

    def predict(self, scene: PerceivedScene, targets) -> PredictionResult:
        rows = scene.rows(targets)
        pos = frozen_time(scene.history[rows], self.horizon, self.velocity_frames)
        return PredictionResult(pos, 0, np.zeros(len(rows), dtype=bool))


BACKENDS = ("torchscript", "onnxruntime")
"""What can run the CS-LSTM (``backend``): its TorchScript module, or ONNX Runtime on a ``torch.onnx`` export of
it built at load (:mod:`cslstm.runtime`; the optional extra ``onnx``). tests/bench/bench_predict.py times both."""


class CSLSTMPredictor(Predictor):
    """CS-LSTM from an exported TorchScript file + sidecar (``cslstm/train.py``). Refuses, at construction,
    a missing/corrupt checkpoint or a sidecar whose grid, frames or units do not match this predictor
    (``cslstm.export.CheckpointError``, a ``ValueError`` naming the file).

    ``grid``: the perception's social grid in the scene's units and lane-id convention
    (conf/grid/sumo.yaml); ``history``/``horizon``: frames of input (+ now) / output; ``units``: the
    scene's length unit; ``velocity_frames``: of the frozen-time fallback; ``num_threads``: torch's
    intra-op threads for the call (null: leave torch's setting alone); ``sha256``: the checkpoint's bytes
    a run recorded (others are refused), or None; ``backend``: what runs the model (:data:`BACKENDS`), the
    TorchScript module itself or a runtime built from it at the first call."""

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
        sha256: str | None = None,
        backend: str = "torchscript",
    ) -> None:
        import torch

        from cslstm.export import CheckpointError, check_against, load
        from cslstm.model import history_offsets

        self.grid = grid
        self.history = int(history)
        self.horizon = int(horizon)
        self.dt = 1.0 / float(frame_rate_hz)
        self.velocity_frames = int(velocity_frames)
        self.path = Path(checkpoint)
        if units not in UNIT_TO_M:
            raise CheckpointError(f"predictor units '{units}' unknown (known: {sorted(UNIT_TO_M)})")
        self.model, self.meta = load(self.path, sha256)  # its numbers checked (cslstm.export.value_problem)
        m = self.meta
        g = m["grid"]
        check_against(
            m,
            self.path,
            grid={"cells": self.grid.cells, "lanes": self.grid.lanes, "cell_length": self.grid.cell_length},
            grid_units=units,
            t_h=self.history,
            t_f_at_least=self.horizon,
            frame_rate_hz=float(frame_rate_hz),
            units=units,
        )
        self.scale = UNIT_TO_M[units] / UNIT_TO_M[m["units"]["length"]]  # scene units -> model units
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
        self.backend = self._check_backend(backend)
        self._backend_model = None
        # Interpolation from the model's points (frames 0, d_s, 2 d_s, ...) to every frame 1..horizon.
        k = np.arange(1, self.horizon + 1) / self.d_s
        self._lo = np.floor(k).astype(np.int64)
        self._hi = np.minimum(self._lo + 1, int(m["t_f"]) // self.d_s)
        self._frac = (k - self._lo)[None, :, None]
        from cslstm.calibrate import stored_rmse

        self.rmse = stored_rmse(m, "cslstm", self.horizon)
        self.fallback_rmse = stored_rmse(m, "frozen_time", self.horizon)

    # ----------------------------------------------------------------------------------- backend
    @staticmethod
    def _check_backend(backend: str) -> str:
        if backend not in BACKENDS:
            raise ValueError(f"predictor backend '{backend}' unknown (known: {', '.join(BACKENDS)})")
        if backend == "onnxruntime":
            from cslstm.runtime import require

            require()  # a missing optional extra is refused here, in one line, not at the first step
        return backend

    def runtime(self):
        """What runs the model: the TorchScript module, or (``backend=onnxruntime``) its ONNX Runtime
        sessions (:mod:`cslstm.runtime`, same entry points), built on first use."""
        if self.backend == "torchscript":
            return self.model
        if self._backend_model is None:
            from cslstm.runtime import onnx_backend

            self._backend_model = onnx_backend(self.path, self.num_threads)
        return self._backend_model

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
        sigma = np.full(out.shape, np.nan)
        modes = probs = mode_pos = mode_sig = None
        if len(use):
            now = h[use, -1]
            if self.keep_modes:  # one call decodes every mode; the most likely one drives, as below
                all_rel, all_sig, all_p = self.model_modes(scene, rows[use])  # (B, K, T_f', 2) x 2, (B, K)
                best = np.argmax(all_p, axis=1)
                rel, sig = all_rel[np.arange(len(use)), best], all_sig[np.arange(len(use)), best]
                K = all_p.shape[1]
                modes = np.full((len(rows), *all_rel.shape[1:]), np.nan)
                probs = np.full((len(rows), K), np.nan)
                modes[use] = now[:, None, None, :] + all_rel
                probs[use] = all_p
                flat = lambda a: a.reshape(-1, *a.shape[2:])  # noqa: E731 - (B, K, ...) -> (B K, ...)
                mode_pos = np.full((len(rows), K, self.horizon, 2), np.nan)
                mode_sig = np.full((len(rows), K, self.horizon, 2), np.nan)
                mode_pos[use] = (np.repeat(now, K, axis=0)[:, None, :] + self._frames(flat(all_rel))).reshape(
                    len(use), K, self.horizon, 2
                )
                mode_sig[use] = self._frames(flat(all_sig)).reshape(len(use), K, self.horizon, 2)
            else:
                rel, sig = self.model_means(scene, rows[use])  # (B, T_f', 2) scene units, relative
            pred = now[:, None, :] + self._frames(rel)
            ok = np.all(np.isfinite(pred), axis=(1, 2))
            out[use[ok]] = pred[ok]
            sigma[use[ok]] = self._frames(sig)[ok]
            fallback[use[~ok]] = True
        return PredictionResult(out, int(fallback.sum()), fallback, modes, probs, sigma, mode_pos, mode_sig)

    def _frames(self, pts: np.ndarray) -> np.ndarray:
        """The model's points ``(B, T_f', 2)`` (frames d_s, 2 d_s, ..., relative) linearly interpolated to
        every frame 1..horizon, from 0 at now."""
        pts = np.concatenate([np.zeros((len(pts), 1, 2)), pts], axis=1)
        return pts[:, self._lo] * (1.0 - self._frac) + pts[:, self._hi] * self._frac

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

    def _to_scene(self, mu, spread: bool = False) -> np.ndarray:
        """Model means ``(..., 2)`` (torch, model units and lateral axis) -> scene units and axis;
        ``spread``: standard deviations (units only, no sign)."""
        mu = mu.double().numpy() / self.scale
        if not spread:
            mu[..., 0] *= self.lat_sign
        return mu

    def model_means(self, scene: PerceivedScene, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The most likely maneuver's mean future ``(B, T_f', 2)`` relative to each target, in scene units,
        and its Gaussian spread ``[sigma_lat, sigma_lon]`` likewise."""
        fut, _, _ = self._run(self.runtime(), self.inputs(scene, rows))
        mu = self._to_scene(fut[:, :, 0:2]).transpose(1, 0, 2)
        return mu, self._to_scene(fut[:, :, 2:4], spread=True).transpose(1, 0, 2)

    def model_modes(self, scene: PerceivedScene, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every maneuver mode's mean future ``(B, K, T_f', 2)`` relative to each target, in scene units,
        its spread likewise, and the modes' probabilities ``(B, K)`` (the export's ``predict_modes``;
        mode = lon x 3 + lat)."""
        modes, lat_p, lon_p = self._run(self.runtime().predict_modes, self.inputs(scene, rows))
        mu = self._to_scene(modes[..., 0:2]).transpose(2, 0, 1, 3)  # (K, T', B, 2) -> (B, K, T', 2)
        sig = self._to_scene(modes[..., 2:4], spread=True).transpose(2, 0, 1, 3)
        probs = lon_p.double().numpy()[:, :, None] * lat_p.double().numpy()[:, None, :]  # (B, lon, lat)
        return mu, sig, probs.reshape(len(rows), -1)
