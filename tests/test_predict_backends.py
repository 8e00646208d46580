"""The CS-LSTM predictor's backends (controller/loop/predictors.py BACKENDS, cslstm/runtime.py): the ONNX
Runtime backend built from the bundled TorchScript file predicts what the TorchScript module does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import compose_config, evaluate_params
from hydra.utils import instantiate

from controller.loop.scene import PerceivedScene
from cslstm import runtime
from cslstm.export import CheckpointError, load
from datagen.dataset import load_split

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "cslstm.pt"
SAME_M = 1e-4
"""Largest difference (m) of a predicted position between the backends."""
SAME_SIGMA_M = 1e-3
"""Largest difference (m) of a predicted spread (float32 exp of the model's log-sigma: larger in absolute
terms for the wide spreads of improbable modes)."""


def predictor(backend: str):
    return evaluate_params("predictors.cslstm", _partial_=True)(checkpoint=CHECKPOINT, backend=backend)


def recorded_scenes(root, n: int = 4) -> list[tuple[PerceivedScene, np.ndarray]]:
    """Frames of the recorded test split with every vehicle observed now as a target (some of them with
    partial or short histories: neighbours padded, targets falling back to frozen time)."""
    split = load_split(root, "test")
    road = instantiate(compose_config("record").road)
    ds = int(split.traj[0, 0])
    frames = np.unique(split.traj[split.traj[:, 0] == ds, 2].astype(np.int64))
    out = []
    for f in frames[np.linspace(len(frames) // 4, len(frames) - 1, n).astype(int)]:
        sc = PerceivedScene.from_split(split, ds, int(f), road)
        out.append((sc, sc.ids[np.all(np.isfinite(sc.history[:, -1]), axis=1)]))
    return out


@pytest.mark.parametrize("keep_modes", [False, True], ids=["most_likely", "modes"])
def test_onnxruntime_predicts_what_torchscript_does(recorded_dataset, keep_modes):
    ts, ort = predictor("torchscript"), predictor("onnxruntime")
    ts.keep_modes = ort.keep_modes = keep_modes
    checked = 0
    for scene, targets in recorded_scenes(recorded_dataset):
        want, got = ts.predict(scene, targets), ort.predict(scene, targets)
        assert got.fallbacks == want.fallbacks
        np.testing.assert_array_equal(got.fallback_mask, want.fallback_mask)
        keys = ("positions", "sigma") + (("mode_positions", "mode_sigma", "mode_probs") if keep_modes else ())
        for key in keys:
            a, b = getattr(want, key), getattr(got, key)
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=key)
            tol = SAME_SIGMA_M if "sigma" in key else SAME_M
            np.testing.assert_allclose(b, a, rtol=0, atol=tol, err_msg=key)
        checked += int(np.sum(~want.fallback_mask))
    assert checked >= 10  # enough targets were predicted by the model, not by the fallback


def test_an_export_that_disagrees_with_the_torchscript_module_is_refused(monkeypatch):
    monkeypatch.setattr(runtime, "PROBE_TOLERANCE", -1.0)  # nothing passes
    model, meta = load(CHECKPOINT)
    backend = runtime.OnnxCSLSTM(model, meta, 1, "checkpoint 'x.pt'")
    with pytest.raises(CheckpointError, match=r"checkpoint 'x.pt': its ONNX export's forward differs"):
        backend(*runtime.probe_inputs(meta))


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match=r"predictor backend 'tvm' unknown \(known: torchscript, onnxruntime\)"):
        predictor("tvm")
