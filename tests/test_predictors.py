"""controller/loop/predictors.py: frozen time, and the CS-LSTM predictor fed exactly as the model was trained."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import compose_config, evaluate_params
from hydra.utils import instantiate

from controller.loop.predictors import CSLSTMPredictor, frozen_time
from controller.loop.scene import PerceivedScene
from cslstm import export as ex
from cslstm.data import TrajectoryBatches, Windows
from cslstm.model import CSLSTM
from datagen.dataset import load_split
from datagen.grid import GridSpec
from datagen.road import Road

TINY = dict(
    input_embedding_size=8,
    encoder_size=16,
    decoder_size=16,
    soc_conv_depth=8,
    conv_3x1_depth=4,
    dyn_embedding_size=8,
)
SUMO_GRID = {"cells": 49, "cell_length": 4.5, "lanes": 3, "left_step": 1}


PARTIAL = {"last_step": 1, "min_history": 10}
"""The sidecar keys of a model with the full-rate last step and partial histories (conf/data/sumo.yaml)."""


def export_tiny(path, grid=SUMO_GRID, poison: bool = False, layout: dict | None = None):
    """A tiny exported CS-LSTM; ``layout``: None (a sidecar without the history-layout keys: the
    reference's layout, full histories only) or :data:`PARTIAL`."""
    torch.manual_seed(0)
    extra = {"last_step": layout["last_step"], "history_mask": True, "velocity_input": True} if layout else {}
    net = CSLSTM(cells=int(grid["cells"]), hist_len=16, fut_len=25, d_s=2, **TINY, **extra).eval()
    if poison:  # a model whose outputs are not finite
        with torch.no_grad():
            for p in net.parameters():
                p.fill_(float("nan"))
    side = {
        "grid": grid,
        "t_h": 30,
        "t_f": 50,
        "d_s": 2,
        "frame_rate_hz": 10.0,
        "units": {"length": "m"},
        "model": TINY | extra,
        **(layout or {}),
    }
    return ex.export(net, path, side), net


def windows(layout: dict | None) -> Windows:
    """The training samples' geometry of a model exported with ``layout``."""
    return (
        Windows(30, 50, 2, **{"last_step": layout["last_step"], "min_history": layout["min_history"]})
        if layout
        else Windows(30, 50, 2)
    )


def cslstm_predictor(checkpoint, **overrides) -> CSLSTMPredictor:
    """The predictor conf/predictor/cslstm.yaml builds, on ``checkpoint``, with ``overrides``."""
    return evaluate_params("predictors.cslstm", _partial_=True)(checkpoint=checkpoint, **overrides)


def road() -> Road:
    cfg = compose_config("record")
    return instantiate(cfg.road)


def test_frozen_time_extrapolates_the_last_velocity():
    t = np.arange(31, dtype=float)
    hist = np.stack(
        [
            np.stack([-4.8 + 0.01 * t, 100.0 + 2.5 * t], axis=1),
            np.stack([-1.6 + 0 * t, 50.0 + 3.0 * t], axis=1),
        ]
    )
    hist[1, -2] = np.nan  # a missed frame: the velocity spans the gap
    out = frozen_time(hist, horizon=50)
    k = np.arange(1, 51)
    np.testing.assert_allclose(out[0, :, 1], 100.0 + 2.5 * (30 + k))
    np.testing.assert_allclose(out[0, :, 0], -4.8 + 0.01 * (30 + k))
    np.testing.assert_allclose(out[1, :, 1], 50.0 + 3.0 * (30 + k))
    scene = PerceivedScene.from_histories([7, 3], hist, road())
    res = evaluate_params("predictors.frozen_time").predict(scene, [3])
    np.testing.assert_allclose(res.positions[0], out[1])
    assert res.fallbacks == 0
    with pytest.raises(ValueError, match=r"targets \[9\] are not in the scene"):
        evaluate_params("predictors.frozen_time").predict(scene, [9])


def scene_at(split, ds_id: int, frame: int) -> PerceivedScene:
    return PerceivedScene.from_split(split, ds_id, frame, road())


@pytest.mark.parametrize("layout", [None, PARTIAL], ids=["reference", "partial"])
def test_cslstm_predictor_feeds_the_model_exactly_as_training_does(recorded_dataset, tmp_path, layout):
    path, net = export_tiny(tmp_path / "m.pt", layout=layout)
    pred = cslstm_predictor(path, grid=GridSpec(**SUMO_GRID))
    split = load_split(recorded_dataset, "test")
    ds = TrajectoryBatches(split, windows(layout), 49)
    counts = np.diff(ds.index.nbr_ptr)
    picks = np.flatnonzero(counts >= 2)[:: max(1, int(np.sum(counts >= 2)) // 5)][:5]
    assert len(picks) >= 3, "the recording should give samples with several neighbours"
    for i in picks:
        row = split.traj[ds.index.rows[i]]
        ds_id, veh, frame = int(row[0]), int(row[1]), int(row[2])
        scene = scene_at(split, ds_id, frame)
        rows = scene.rows([veh])
        hist, nbrs, nb, cell = pred.inputs(scene, rows)
        want = ds[np.array([i])]
        torch.testing.assert_close(hist, want["hist"])
        # the same neighbours in the same cells (order aside)
        o1, o2 = torch.argsort(cell), torch.argsort(want["nbr_cell"])
        torch.testing.assert_close(cell[o1], want["nbr_cell"][o2])
        torch.testing.assert_close(nbrs[:, o1], want["nbrs"][:, o2], equal_nan=True)
        # and the predicted positions are the model's mean, interpolated to 0.1 s
        with torch.no_grad():
            fut, _, _ = net(want["hist"], want["nbrs"], want["nbr_batch"], want["nbr_cell"])
        res = pred.predict(scene, [veh])
        now = scene.history[rows[0], -1]
        np.testing.assert_allclose(res.positions[0, 1::2], now + fut[:, 0, :2].double().numpy(), atol=1e-4)
        assert res.fallbacks == 0


def test_a_late_appearing_vehicle_is_fed_as_a_training_sample_of_the_same_frames(recorded_dataset, tmp_path):
    """A target the perception has seen for 1.5 s only (NaN before, as controller.loop.perception pads a
    late vehicle), with neighbours whose tracks start late too: the predictor's inputs equal the training
    sample whose history is cut to the same frames (cslstm.data), NaN for NaN; below min_history frames
    the target gets frozen time."""
    path, net = export_tiny(tmp_path / "m.pt", layout=PARTIAL)
    pred = cslstm_predictor(path, grid=GridSpec(**SUMO_GRID))
    split = load_split(recorded_dataset, "train")
    ds = TrajectoryBatches(split, windows(PARTIAL), 49)
    short = ds.index.nbr_frames < 29  # the oldest history point is 29 frames back
    late_nbr = np.unique(np.searchsorted(ds.index.nbr_ptr, np.flatnonzero(short), side="right") - 1)
    assert len(late_nbr) >= 2, "the recording should have neighbours that entered less than 3 s earlier"
    for i in late_nbr[:: max(1, len(late_nbr) // 3)][:3]:
        row = split.traj[ds.index.rows[i]]
        ds_id, veh, frame = int(row[0]), int(row[1]), int(row[2])
        scene = scene_at(split, ds_id, frame)
        r = scene.rows([veh])
        scene.history[r[0], : 31 - 16] = np.nan  # seen for the last 15 frames + now
        ds.index.hist_frames[i] = 15
        hist, nbrs, nb, cell = pred.inputs(scene, r)
        want = ds[np.array([i])]
        assert torch.isnan(want["hist"]).any() and torch.isnan(want["nbrs"]).any()
        torch.testing.assert_close(hist, want["hist"], equal_nan=True)
        o1, o2 = torch.argsort(cell), torch.argsort(want["nbr_cell"])
        torch.testing.assert_close(cell[o1], want["nbr_cell"][o2])
        torch.testing.assert_close(nbrs[:, o1], want["nbrs"][:, o2], equal_nan=True)
        res = pred.predict(scene, [veh])
        assert res.fallbacks == 0
        with torch.no_grad():
            fut, _, _ = net(want["hist"], want["nbrs"], want["nbr_batch"], want["nbr_cell"])
        now = scene.history[r[0], -1]
        np.testing.assert_allclose(res.positions[0, 1::2], now + fut[:, 0, :2].double().numpy(), atol=1e-4)
        scene.history[r[0], : 31 - 9] = np.nan  # seen for 8 frames only: below min_history
        res = pred.predict(scene, [veh])
        assert res.fallbacks == 1
        np.testing.assert_allclose(res.positions[0], frozen_time(scene.history[r], 50)[0])


def test_batched_prediction_equals_one_by_one(recorded_dataset, tmp_path):
    path, _ = export_tiny(tmp_path / "m.pt")
    pred = cslstm_predictor(path, grid=GridSpec(**SUMO_GRID))
    split = load_split(recorded_dataset, "train")
    row = split.traj[len(split.traj) // 2]
    scene = scene_at(split, int(row[0]), int(row[2]))
    full = np.flatnonzero(np.all(np.isfinite(scene.history), axis=(1, 2)))[:5]
    targets = scene.ids[full]
    together = pred.predict(scene, targets).positions
    for k, t in enumerate(targets):
        np.testing.assert_allclose(pred.predict(scene, [t]).positions[0], together[k], atol=1e-4)


def test_non_finite_predictions_and_short_histories_fall_back_to_frozen_time(recorded_dataset, tmp_path):
    path, _ = export_tiny(tmp_path / "bad.pt", poison=True)
    pred = cslstm_predictor(path, grid=GridSpec(**SUMO_GRID))
    split = load_split(recorded_dataset, "train")
    row = split.traj[len(split.traj) // 3]
    scene = scene_at(split, int(row[0]), int(row[2]))
    scene.history[0, 0] = np.nan  # vehicle 0 now lacks a full history
    targets = scene.ids[:3]
    res = pred.predict(scene, targets)
    assert res.fallbacks == 3 and res.fallback_mask.all()
    np.testing.assert_allclose(res.positions, frozen_time(scene.history[:3], 50))


def test_a_sidecar_of_another_grid_or_rate_is_refused(tmp_path):
    path, _ = export_tiny(
        tmp_path / "ngsim.pt", grid={"cells": 13, "cell_length": 15.0, "lanes": 3, "left_step": -1}
    )
    with pytest.raises(ex.CheckpointError, match=r"ngsim.pt' was trained on a 3 x 13 grid"):
        cslstm_predictor(path, grid=GridSpec(**SUMO_GRID))
    path, _ = export_tiny(tmp_path / "ok.pt")
    with pytest.raises(ex.CheckpointError, match="trained at 10.0 Hz"):
        cslstm_predictor(path, grid=GridSpec(**SUMO_GRID), frame_rate_hz=25)
    with pytest.raises(ex.CheckpointError, match="missing checkpoint"):
        cslstm_predictor(tmp_path / "nope.pt")


def test_keep_modes_returns_every_maneuver_mode_and_drives_with_the_most_likely(recorded_dataset, tmp_path):
    path, _ = export_tiny(tmp_path / "m.pt")
    pred = cslstm_predictor(path, grid=GridSpec(**SUMO_GRID))
    split = load_split(recorded_dataset, "train")
    row = split.traj[len(split.traj) // 2]
    scene = scene_at(split, int(row[0]), int(row[2]))
    scene.history[0, 0] = np.nan  # the first target lacks a full history: frozen time, no modes
    targets = scene.ids[:4]
    plain = pred.predict(scene, targets)
    assert plain.modes is None and plain.mode_probs is None  # off by default (the evaluation)
    pred.keep_modes = True
    res = pred.predict(scene, targets)
    np.testing.assert_allclose(res.positions, plain.positions, atol=1e-4)  # the same forecast drives
    assert res.modes.shape == (4, 6, 25, 2) and res.mode_probs.shape == (4, 6)
    assert np.all(np.isnan(res.modes[0])) and res.fallback_mask[0]
    np.testing.assert_allclose(res.mode_probs[1:].sum(axis=1), 1.0, atol=1e-6)
    best = np.argmax(res.mode_probs[1:], axis=1)
    most_likely = res.modes[np.arange(1, 4), best]  # at the model's points: every d_s = 2 frames
    np.testing.assert_allclose(most_likely, res.positions[1:, 1::2], atol=1e-4)
    assert np.ptp(res.modes[1:, :, -1, 0], axis=1).max() > 0  # the modes differ
