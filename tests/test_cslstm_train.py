"""CS-LSTM training: data pipeline, loss decreasing on a tiny recorded set, resume from ``last``, the NGSIM
``.mat`` loader, NaN loss, and one-line errors on bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import lightning.pytorch as L
import numpy as np
import pytest
import synthetic
import torch
from conftest import ROOT, compose_config
from torch.nn import functional as F

from cslstm.data import BatchSampler, TrajectoryBatches, Windows, load_batches
from cslstm.export import CheckpointError
from cslstm.model import CSLSTM, masked_mse
from cslstm.module import NonFiniteLossError
from cslstm.train import run
from datagen.dataset import DatasetError, load_split

TINY_MODEL = [
    "model.input_embedding_size=8",
    "model.encoder_size=16",
    "model.decoder_size=16",
    "model.soc_conv_depth=8",
    "model.conv_3x1_depth=4",
    "model.dyn_embedding_size=8",
]


def tiny_cfg(tmp: Path, root: Path, *extra: str):
    return compose_config(
        "train",
        TINY_MODEL
        + [
            f"data.root={root}",
            "data.batch_size=32",
            "data.eval_batch_size=128",
            f"ckpt_dir={tmp / 'ck'}",
            f"log_dir={tmp / 'logs'}",
            f"export_path={tmp / 'ck' / 'cslstm.pt'}",
            "trainer.enable_progress_bar=false",
            "trainer.num_sanity_val_steps=0",
            "trainer.log_every_n_steps=1",
            "trainer.limit_train_batches=4",
            "trainer.limit_val_batches=2",
            *extra,
        ],
    )


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    return synthetic.write_dataset(tmp_path_factory.mktemp("synth") / "sumo", "sumo")


@pytest.fixture(scope="module")
def synth_ngsim(tmp_path_factory) -> Path:
    return synthetic.write_dataset(tmp_path_factory.mktemp("synth") / "ngsim", "ngsim")


def test_batch_sampler_is_seeded_per_epoch_and_sharded():
    s = BatchSampler(103, 10, shuffle=True, seed=3)
    a = [b.copy() for b in s]
    s.set_epoch(1)
    b = [x.copy() for x in s]
    s.set_epoch(0)
    assert all(np.array_equal(x, y) for x, y in zip(a, list(s), strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert len(a) == 11 and sorted(np.concatenate(a).tolist()) == list(range(103))
    assert len(BatchSampler(103, 10, shuffle=True, drop_last=True)) == 10


def test_training_batches_are_disjoint_and_equal_in_number_across_ranks(monkeypatch):
    per_rank = []
    for rank in range(2):
        monkeypatch.setattr(BatchSampler, "_rank_world", staticmethod(lambda r=rank: (r, 2)))
        s = BatchSampler(103, 10, shuffle=True, seed=3)
        per_rank.append([b.copy() for b in s])
        assert len(per_rank[-1]) == len(s) == 5  # 11 batches, 5 whole ones per rank
    a, b = (np.concatenate(x) for x in per_rank)
    assert not set(a.tolist()) & set(b.tolist())


def test_training_loss_fits_the_means_by_squared_error_in_mse_mode(synth):
    from cslstm.model import masked_mse
    from cslstm.module import training_loss

    ds = TrajectoryBatches(load_split(synth, "train"), Windows(30, 50, 2), 49)
    torch.manual_seed(0)
    net = CSLSTM(
        cells=49,
        hist_len=16,
        fut_len=25,
        d_s=2,
        input_embedding_size=8,
        encoder_size=16,
        decoder_size=16,
        soc_conv_depth=8,
        conv_3x1_depth=4,
        dyn_embedding_size=8,
        velocity_input=True,
    )
    b = ds[np.arange(32)]
    head = net.op.weight  # rows 0:2 give the means, 2:5 the spreads and correlation
    parts = training_loss(net, b, pretraining=False, mean_loss="mse")
    assert set(parts) == {"loss", "nll", "mse", "ce"}
    (g,) = torch.autograd.grad(parts["loss"], head)
    net.zero_grad()
    pred, _, _ = net.teacher_forced(
        b["hist"],
        b["nbrs"],
        b["nbr_batch"],
        b["nbr_cell"],
        F.one_hot(b["lat"], 3).float(),
        F.one_hot(b["lon"], 2).float(),
    )
    (g_mse,) = torch.autograd.grad(masked_mse(pred, b["fut"], b["fut_mask"]), head)
    torch.testing.assert_close(g[0:2], g_mse[0:2])  # the NLL does not reach the means
    assert g[2:].abs().sum() > 0  # ... but does fit the spreads
    pre = training_loss(net, b, pretraining=True)
    assert set(pre) == {"loss", "mse"} and torch.isclose(pre["loss"], pre["mse"])


def test_evaluation_batches_cover_every_sample_once_across_ranks(monkeypatch):
    seen = []
    for rank in range(3):
        monkeypatch.setattr(BatchSampler, "_rank_world", staticmethod(lambda r=rank: (r, 3)))
        s = BatchSampler(7, 4, shuffle=False)
        mine = list(s)
        assert len(mine) == len(s) >= 1
        seen += np.concatenate(mine).tolist()
    assert sorted(seen) == list(range(7))


def test_batches_are_gathered_whole(synth):
    ds = TrajectoryBatches(load_split(synth, "train"), Windows(30, 50, 2), 49)
    ids = np.arange(0, 40, 3)
    b = ds[ids]
    assert b["hist"].shape == (16, len(ids), 2) and b["fut"].shape == (25, len(ids), 2)
    assert b["nbrs"].shape[0] == 16 and b["nbrs"].shape[1] == len(b["nbr_batch"]) == len(b["nbr_cell"])
    assert torch.all(b["hist"][-1] == 0)
    # the same samples one by one
    for k, i in enumerate(ids[:4]):
        one = ds[np.array([i])]
        torch.testing.assert_close(one["hist"][:, 0], b["hist"][:, k])
        torch.testing.assert_close(one["nbrs"], b["nbrs"][:, b["nbr_batch"] == k])


def test_training_split_cuts_a_seeded_share_of_the_histories(synth):
    """conf/data/sumo.yaml: partial_share of the training samples get a history of min_history .. t_h - 1
    frames, NaN before (the closed loop's padding of a late vehicle); validation and test keep theirs."""
    cfg = compose_config("train", [f"data.root={synth}", "data.partial_share=0.3"])
    tr = load_batches(cfg.data, "train", seed=3)
    frames = tr.index.hist_frames
    np.testing.assert_array_equal(frames, load_batches(cfg.data, "train", seed=3).index.hist_frames)
    assert not np.array_equal(frames, load_batches(cfg.data, "train", seed=4).index.hist_frames)
    cut = frames < 30
    assert 0.2 < cut.mean() < 0.4 and frames.min() >= cfg.data.min_history == 10
    ids = np.flatnonzero(cut)[:40]
    b = tr[ids]
    back = -tr.win.hist_offsets  # frames back of each history point
    unseen = back[:, None] > frames[ids][None, :]
    assert torch.equal(torch.isnan(b["hist"]).any(-1), torch.from_numpy(unseen))
    assert torch.isfinite(b["hist"][-2:]).all() and torch.isfinite(b["fut"]).all()
    assert np.all(load_batches(cfg.data, "val").index.hist_frames == 30)
    norm = tr.normalisation()
    assert all(np.isfinite(v).all() for k, v in norm.items() if k != "n_samples")


def test_a_list_of_roots_trains_on_their_union(tmp_path, synth):
    other = synthetic.write_dataset(tmp_path / "other", "sumo", seed=5)
    no_cut = "data.partial_share=0"  # (the cut's draws are per split: the union's differ from each part's)
    both = load_batches(compose_config("train", [f"data.root=[{synth},{other}]", no_cut]).data, "train")
    one = [
        load_batches(compose_config("train", [f"data.root={r}", no_cut]).data, "train")
        for r in (synth, other)
    ]
    assert len(both) == len(one[0]) + len(one[1])
    ds_ids = np.unique(both.traj[both.index.rows, 0])
    assert len(ds_ids) == 2  # the second dataset's dsId 1 became 2
    b, a = both[np.arange(len(one[0]), len(one[0]) + 5)], one[1][np.arange(5)]
    for k in ("hist", "nbrs", "fut", "nbr_cell"):
        torch.testing.assert_close(b[k], a[k], equal_nan=True)
    side = run(
        tiny_cfg(tmp_path, synth, f"data.root=[{synth},{other}]", "trainer.max_epochs=1", "export=false")
    )
    parts = side["dataset"]["parts"]
    assert [p["root"] for p in parts] == [str(synth), str(other)] and side["dataset"]["root"] == [
        str(synth),
        str(other),
    ]
    with pytest.raises(DatasetError, match="lists a folder twice"):
        load_batches(compose_config("train", [f"data.root=[{synth},{synth}]"]).data, "train")


def test_loss_decreases_on_a_tiny_recorded_set(recorded_dataset):
    cfg = compose_config("train", [f"data.root={recorded_dataset}"])
    ds = load_batches(cfg.data, "train")
    norm = ds.normalisation()
    torch.manual_seed(0)
    net = CSLSTM(
        cells=49,
        hist_len=16,
        fut_len=25,
        d_s=2,
        input_embedding_size=16,
        encoder_size=32,
        decoder_size=32,
        soc_conv_depth=16,
        conv_3x1_depth=8,
        dyn_embedding_size=16,
        input_scale=norm["input_scale"],
        output_scale=norm["output_scale_residual"],
        velocity_input=True,
        velocity_scale=norm["velocity_scale"],
    )
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    sampler = BatchSampler(len(ds), 64, shuffle=True, seed=0)
    batches = [ds[i] for _, i in zip(range(6), sampler, strict=False)]

    def loss_on(b):
        lat = F.one_hot(b["lat"], 3).float()
        lon = F.one_hot(b["lon"], 2).float()
        pred, _, _ = net.teacher_forced(b["hist"], b["nbrs"], b["nbr_batch"], b["nbr_cell"], lat, lon)
        return masked_mse(pred, b["fut"], b["fut_mask"])

    def mean_loss() -> float:
        with torch.no_grad():
            return float(np.mean([loss_on(b).item() for b in batches]))

    before = mean_loss()
    for step in range(60):
        loss = loss_on(batches[step % len(batches)])
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = mean_loss()
    assert np.isfinite(before) and after < 0.7 * before, (before, after)


class _Kill(L.Callback):
    """Simulates a killed run: dies at the start of ``epoch`` (after that epoch's predecessor was saved)."""

    def __init__(self, epoch: int) -> None:
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        if trainer.current_epoch == self.epoch:
            raise RuntimeError("killed")


def _weights(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def test_resume_from_last_reaches_the_same_state(tmp_path, synth):
    common = ["trainer.max_epochs=3", "module.pretrain_epochs=1", "export=false"]
    run(tiny_cfg(tmp_path / "a", synth, *common))
    with pytest.raises(RuntimeError, match="killed"):
        run(tiny_cfg(tmp_path / "b", synth, *common), extra_callbacks=(_Kill(2),))
    assert torch.load(tmp_path / "b" / "ck" / "last.ckpt", weights_only=True)["epoch"] == 1
    run(tiny_cfg(tmp_path / "b", synth, *common, "ckpt_path=last"))
    a, b = _weights(tmp_path / "a" / "ck" / "last.ckpt"), _weights(tmp_path / "b" / "ck" / "last.ckpt")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-7, msg=k)
    ca = torch.load(tmp_path / "a" / "ck" / "last.ckpt", weights_only=True)
    cb = torch.load(tmp_path / "b" / "ck" / "last.ckpt", weights_only=True)
    assert ca["global_step"] == cb["global_step"] and ca["epoch"] == cb["epoch"] == 2


class _NeverImproves(L.Callback):
    """Makes ``val/score`` rise every epoch, so the best checkpoint stays at epoch 0."""

    def on_validation_end(self, trainer, pl_module) -> None:
        trainer.callback_metrics["val/score"] = torch.tensor(float(trainer.current_epoch))


def test_last_is_the_last_epoch_when_the_score_does_not_improve(tmp_path, synth):
    common = ["trainer.max_epochs=4", "module.pretrain_epochs=1", "export=false"]
    with pytest.raises(RuntimeError, match="killed"):
        run(tiny_cfg(tmp_path, synth, *common), extra_callbacks=(_NeverImproves(), _Kill(3)))
    ck = tmp_path / "ck"
    assert torch.load(ck / "best.ckpt", weights_only=True)["epoch"] == 0
    assert torch.load(ck / "last.ckpt", weights_only=True)["epoch"] == 2
    run(tiny_cfg(tmp_path, synth, *common, "ckpt_path=last"), extra_callbacks=(_NeverImproves(),))
    assert torch.load(ck / "last.ckpt", weights_only=True)["epoch"] == 3
    assert sorted(p.name for p in ck.iterdir()) == ["best.ckpt", "last.ckpt"]  # no temporary file left


def test_last_every_n_steps(tmp_path, synth):
    saved = []

    class Steps(L.Callback):
        def on_save_checkpoint(self, trainer, pl_module, checkpoint) -> None:
            saved.append(trainer.global_step)

    cfg = tiny_cfg(
        tmp_path,
        synth,
        "trainer.max_epochs=1",
        "module.pretrain_epochs=1",
        "export=false",
        "trainer.limit_val_batches=0",
        "last_checkpoint.every_n_epochs=null",
        "last_checkpoint.every_n_train_steps=2",
    )
    run(cfg, extra_callbacks=(Steps(),))
    assert saved == [2, 4]
    assert torch.load(tmp_path / "ck" / "last.ckpt", weights_only=True)["global_step"] == 4


def test_a_checkpoint_write_killed_midway_leaves_the_older_one_whole(tmp_path, monkeypatch):
    from cslstm.checkpoint import AtomicCheckpointIO

    io = AtomicCheckpointIO()
    path = tmp_path / "ck" / "last.ckpt"
    io.save_checkpoint({"epoch": 1, "w": torch.ones(3)}, path)
    staging = tmp_path / "tmpdir"
    staging.mkdir()
    monkeypatch.setenv("TMPDIR", str(staging))

    def killed(obj, f):
        Path(f).write_bytes(b"\x80partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", killed)
    with pytest.raises(KeyboardInterrupt):
        io.save_checkpoint({"epoch": 2, "w": torch.zeros(3)}, path)
    assert torch.load(path, weights_only=True)["epoch"] == 1
    assert [p.name for p in path.parent.iterdir()] == ["last.ckpt"] and not any(staging.iterdir())


def test_a_fresh_run_into_another_runs_checkpoints_is_refused(tmp_path, synth):
    from cslstm.train import TrainConfigError

    common = ["trainer.max_epochs=1", "module.pretrain_epochs=1", "export=false"]
    run(tiny_cfg(tmp_path, synth, *common))
    before = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "ck").iterdir()}
    with pytest.raises(TrainConfigError, match=r"holds another run's checkpoints \(best.ckpt, last.ckpt\)"):
        run(tiny_cfg(tmp_path, synth, *common))
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "ck").iterdir()} == before
    run(tiny_cfg(tmp_path, synth, *common, "ckpt_overwrite=true"))
    assert torch.load(tmp_path / "ck" / "last.ckpt", weights_only=True)["epoch"] == 0


class _CtrlC(L.Callback):
    def on_train_epoch_start(self, trainer, pl_module) -> None:
        if trainer.current_epoch == 1:
            raise KeyboardInterrupt


def test_ctrl_c_in_training_is_one_line_naming_what_was_kept(tmp_path, synth):
    import signal

    from cslstm.train import TrainingInterrupted

    handler = signal.getsignal(signal.SIGINT)
    with pytest.raises(
        TrainingInterrupted, match=r"kept .*last.ckpt \(epoch 0\).*resume with ckpt_path=last"
    ):
        run(tiny_cfg(tmp_path, synth, "trainer.max_epochs=3", "export=false"), extra_callbacks=(_CtrlC(),))
    assert signal.getsignal(signal.SIGINT) is handler  # Lightning's SIG_IGN undone
    assert torch.load(tmp_path / "ck" / "last.ckpt", weights_only=True)["epoch"] == 0


def test_train_exports_a_sidecar_with_test_metrics(tmp_path, synth):
    side = run(tiny_cfg(tmp_path, synth, "trainer.max_epochs=2", "module.pretrain_epochs=1"))
    pt = tmp_path / "ck" / "cslstm.pt"
    meta = json.loads(pt.with_suffix(".json").read_text())
    assert meta == json.loads(json.dumps(side | {"format": meta["format"]}))
    assert meta["grid"] == {"cells": 49, "cell_length": 4.5, "lanes": 3, "left_step": 1}
    assert (meta["t_h"], meta["t_f"], meta["d_s"], meta["units"]["length"]) == (30, 50, 2, "m")
    assert meta["dataset"]["digest"] == synthetic.read_meta(synth)["digest"]
    t = meta["test_metrics"]
    assert t["horizons_s"] == [1, 2, 3, 4, 5] and len(t["rmse_m"]["cslstm"]) == 5 and t["n_samples"] > 0
    assert all(np.isfinite(t["rmse_m"]["frozen_time"]))
    assert (tmp_path / "ck" / "best.ckpt").exists() and (tmp_path / "ck" / "last.ckpt").exists()
    # the closed loop's margins: validation RMSE per step of the model and of frozen time, stored at export
    cal = meta["calibration"]
    assert cal["split"] == "val" and cal["frames"] == list(range(2, 51, 2)) and cal["n_samples"] > 0
    for p in ("cslstm", "frozen_time"):
        assert all(len(cal[p][a]) == 25 and np.all(np.isfinite(cal[p][a])) for a in ("lon", "lat"))
    assert cal["frozen_time"]["lon"][-1] > cal["frozen_time"]["lon"][0] > 0
    # cslstm/calibrate.py stores the same into the export, the weights unchanged
    from cslstm import export as ex
    from cslstm.calibrate import run as calibrate
    from cslstm.calibrate import stored_rmse

    weights = {k: v.clone() for k, v in torch.jit.load(str(pt)).state_dict().items()}
    again = calibrate(compose_config("cslstm_calibrate", [f"checkpoint={pt}", f"data.root={synth}"]))
    model, side2 = ex.load(pt)
    assert side2["calibration"] == again and side2 == json.loads(pt.with_suffix(".json").read_text())
    assert {k: v for k, v in side2.items() if k != "calibration"} == {
        k: v for k, v in meta.items() if k != "calibration"
    }
    for p in ("cslstm", "frozen_time"):
        for a in ("lon", "lat"):
            assert again[p][a] == pytest.approx(cal[p][a], rel=1e-5, abs=1e-9)
    assert all(torch.equal(v, weights[k]) for k, v in model.state_dict().items())
    rmse = stored_rmse(side2, "frozen_time", 50)  # per frame 1..50: [lat, lon], linear between points
    assert rmse.shape == (50, 2)
    assert rmse[1, 1] == pytest.approx(again["frozen_time"]["lon"][0])
    assert rmse[0, 1] == pytest.approx(rmse[1, 1] / 2)
    # the evaluation script on that export
    from cslstm.evaluate import run as evaluate

    res = evaluate(
        compose_config(
            "cslstm_evaluate",
            [
                f"checkpoint={pt}",
                f"data.root={synth}",
                f"out_dir={tmp_path / 'ev'}",
                "n_plot=2",
                # the synthetic traffic wobbles and brakes gently: every history counts as quiet, and 0.1 m/s^2
                # as braking
                "unannounced.quiet_accel=100",
                "unannounced.brake_accel=0.1",
            ],
        )
    )
    assert json.loads((tmp_path / "ev" / "metrics.json").read_text())["rmse_m"] == res["rmse_m"]
    antic = res["anticipation"]  # every trigger at both matched false-alarm rates, and the figure
    for p in ("cslstm", "cslstm_footprint", "frozen_time"):
        for rate in ("fa_0.01", "fa_0.05"):
            assert antic[p][rate]["false_alarm_rate"] <= float(rate[3:]) + 1e-12
        assert set(antic[p]["auc"]) == {"0-1s", "1-2s", "2-3s"}
    assert (tmp_path / "ev" / "anticipation.png").is_file()
    assert res["rmse_m"]["cslstm"] == pytest.approx(t["rmse_m"]["cslstm"], rel=1e-4)
    for axis, m in res["maneuvers"].items():  # base rates and confusion matrix beside each accuracy
        conf = np.array(m["confusion"])
        assert conf.sum() == res["n_samples"] and conf.shape == (len(m["classes"]),) * 2
        assert m["accuracy"] == pytest.approx(res["maneuver_accuracy"][axis])
        assert m["accuracy"] == pytest.approx(np.trace(conf) / conf.sum())
        assert (
            m["base_rate"] == pytest.approx(list(conf.sum(1) / conf.sum()))
            and max(m["base_rate"]) == m["majority_accuracy"]
        )
    assert len(res["nll"]["cslstm_most_likely"]) == 5
    from cslstm.analysis import run as analyse  # docs/training.md error analysis, same export and split

    a = analyse(
        compose_config(
            "cslstm_analysis", [f"checkpoint={pt}", f"data.root={synth}", f"out_dir={tmp_path / 'ev'}"]
        )
    )
    assert a["frozen_time_rmse_m"] == pytest.approx(res["rmse_m"]["frozen_time"][-1], rel=1e-9)
    assert 0 <= a["calm_share"] <= 1 and 0 <= a["calm_share_of_frozen_time_squared_error"] <= 1
    assert a["calm_rmse_share_m"] <= a["frozen_time_rmse_m"] and a["median_error_m"]["cslstm"] > 0
    assert (tmp_path / "ev" / "fig3_longitudinal.png").exists()
    # lon / lat apart: the same samples as the whole, split by axis
    for i in range(5):
        assert res["rmse_m"]["cslstm"][i] == pytest.approx(
            np.hypot(res["rmse_lon_m"]["cslstm"][i], res["rmse_lat_m"]["cslstm"][i]), rel=1e-5
        )
        assert res["rmse_m"]["frozen_time"][i] == pytest.approx(
            np.hypot(res["rmse_lon_m"]["frozen_time"][i], res["rmse_lat_m"]["frozen_time"][i]), rel=1e-9
        )
    u = res["unannounced_braking"]
    assert 0 < u["share_of_samples"] < 1 and u["n_samples"] > 0
    for k in ("share_of_frozen_time_se", "share_of_cslstm_se"):
        assert all(0 <= v <= 1 for v in u[k])
    # exact elsewhere, CS-LSTM's squared error would be theirs alone: (ratio on them)^2 x their share of
    # frozen time's squared error
    for e, r, f in zip(
        u["cslstm_over_frozen_time_if_exact_elsewhere"],
        u["cslstm_over_frozen_time_on_them"],
        u["share_of_frozen_time_se"],
        strict=True,
    ):
        assert e**2 == pytest.approx(r**2 * f, rel=1e-9)
    # a checkpoint of another shape: the NGSIM grid's data config
    with pytest.raises(CheckpointError, match="cslstm.pt' was trained on a 3 x 49 grid"):
        evaluate(compose_config("cslstm_evaluate", [f"checkpoint={pt}", "data=ngsim", f"data.root={synth}"]))
    # resuming with a model of another size
    with pytest.raises(CheckpointError, match="last.ckpt' is of another shape"):
        run(tiny_cfg(tmp_path, synth, "model.encoder_size=24", "ckpt_path=last"))


def test_ngsim_mat_files_train(tmp_path, synth_ngsim):
    # the reference's loss and input (the SUMO runs of this file use the project's defaults)
    cfg = tiny_cfg(
        tmp_path,
        synth_ngsim,
        "data=ngsim",
        "trainer.max_epochs=1",
        "module.pretrain_epochs=0",
        "module.mean_loss=nll",
        "model.velocity_input=false",
    )
    assert cfg.data.grid.cells == 13 and cfg.data.units == "ft"
    ds = load_batches(cfg.data, "train")
    b = ds[np.arange(len(ds))]
    # NGSIM: lane ids and localX grow to the right; the left lane (cells 0..12) holds smaller localX.
    left = b["nbr_cell"] < 13
    right = b["nbr_cell"] >= 26
    assert left.any() and right.any()
    assert torch.all(b["nbrs"][-1, left, 0] < 0) and torch.all(b["nbrs"][-1, right, 0] > 0)
    side = run(cfg)
    assert (
        side["grid"]["cells"] == 13 and side["units"]["length"] == "ft" and side["dataset"]["digest"] is None
    )
    assert (
        side["model"]["velocity_input"] is False
        and np.isfinite(side["test_metrics"]["rmse_m"]["cslstm"]).all()
    )


def test_recorder_mat_output_reads_with_the_same_loader(tmp_path):
    root = synthetic.write_dataset(tmp_path / "mat", "sumo", fmt="mat")
    cfg = compose_config("train", [f"data.root={root}"])
    a = load_batches(cfg.data, "train")
    npz = synthetic.write_dataset(tmp_path / "npz", "sumo")
    b = load_batches(compose_config("train", [f"data.root={npz}"]).data, "train")
    assert len(a) == len(b) and np.array_equal(a.index.nbr_cell, b.index.nbr_cell)


class _Poison(L.Callback):
    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step >= self.step:
            batch["hist"].fill_(float("nan"))


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path, synth):
    cfg = tiny_cfg(tmp_path, synth, "trainer.max_epochs=3", "module.pretrain_epochs=1")
    with pytest.raises(NonFiniteLossError, match="non-finite training loss") as e:
        run(cfg, extra_callbacks=(_Poison(6),))
    assert "\n" not in str(e.value)
    ck = torch.load(tmp_path / "ck" / "last.ckpt", weights_only=True)
    assert ck["epoch"] == 0 and ck["global_step"] == 4
    assert all(torch.isfinite(v).all() for v in ck["state_dict"].values())
    assert not (tmp_path / "ck" / "cslstm.pt").exists()


def test_bad_inputs_are_one_line_errors(tmp_path, synth, synth_ngsim):
    with pytest.raises(DatasetError, match="no dataset in"):
        run(tiny_cfg(tmp_path, tmp_path / "nothing"))
    with pytest.raises(DatasetError, match=r"meta.json'.*grid"):
        run(tiny_cfg(tmp_path, synth, "data.grid.cells=13"))
    with pytest.raises(DatasetError, match=r"meta.json'.*frame rate 10.0 Hz"):
        run(tiny_cfg(tmp_path, synth, "data.frame_rate_hz=25"))
    with pytest.raises(DatasetError, match=r"no meta.json in .*data.require_meta=false"):
        run(tiny_cfg(tmp_path, synth_ngsim, "data=sumo"))
    with pytest.raises(DatasetError, match=r"TrainSet.mat'.*39 grid columns.*147"):
        run(tiny_cfg(tmp_path, synth_ngsim, "data=sumo", "data.require_meta=false"))
    for size in (0, -4):
        with pytest.raises(DatasetError, match=rf"data.batch_size must be a whole number >= 1, got {size}"):
            run(tiny_cfg(tmp_path, synth, f"data.batch_size={size}"))
    listed = tmp_path / "listed"
    shutil.copytree(synth, listed)
    (listed / "meta.json").write_text("[1, 2, 3]")
    with pytest.raises(DatasetError, match=r"meta.json': holds a JSON list, not an object"):
        run(tiny_cfg(tmp_path, listed))
    changed = tmp_path / "changed"
    shutil.copytree(synth, changed)
    with open(changed / "ValSet.npz", "r+b") as f:
        f.seek(-5, 2)
        f.write(b"\x00")
    with pytest.raises(DatasetError, match=r"ValSet.npz' has SHA-256 .* its meta.json records"):
        run(tiny_cfg(tmp_path, changed))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "TrainSet.npz").write_bytes(b"garbage")
    with pytest.raises(DatasetError, match="no meta.json in"):
        run(tiny_cfg(tmp_path, bad))
    with pytest.raises(DatasetError, match="corrupt dataset file .*TrainSet.npz"):
        run(tiny_cfg(tmp_path, bad, "data.require_meta=false"))
    with pytest.raises(CheckpointError, match="no checkpoint"):
        run(tiny_cfg(tmp_path / "fresh", synth, "ckpt_path=last"))
    proc = subprocess.run(
        [sys.executable, "cslstm/train.py", f"data.root={tmp_path / 'nothing'}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0
    assert proc.stderr.strip().splitlines() == [
        f"error: no dataset in '{tmp_path / 'nothing'}': expected TrainSet.npz or TrainSet.mat (run datagen/record.py)"
    ]


def test_ddp_on_two_cpu_processes_runs_from_the_command_line(tmp_path, synth):
    """``trainer.accelerator=cpu trainer.devices=2 trainer.strategy=ddp``: Lightning's own DDP, the path to
    many GPUs and nodes, through the real script (Lightning relaunches it per rank)."""

    ov = [o for o in TINY_MODEL] + [
        f"data.root={synth}",
        "data.batch_size=32",
        f"ckpt_dir={tmp_path / 'ck'}",
        f"log_dir={tmp_path / 'logs'}",
        f"export_path={tmp_path / 'ck' / 'cslstm.pt'}",
        "trainer.enable_progress_bar=false",
        "trainer.max_epochs=2",
        "module.pretrain_epochs=1",
        "trainer.limit_train_batches=3",
        "trainer.limit_val_batches=2",
        "trainer.accelerator=cpu",
        "trainer.devices=2",
        "trainer.strategy=ddp",
    ]
    p = subprocess.run(
        [sys.executable, "cslstm/train.py", *ov], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "GLOBAL_RANK: 1" in p.stdout + p.stderr
    side = json.loads((tmp_path / "ck" / "cslstm.json").read_text())
    assert side["training"]["epochs"] == 2 and np.isfinite(side["test_metrics"]["rmse_m"]["cslstm"]).all()


class _Payload:
    """Pickled as ``open(marker, "w")``: unpickling it creates ``marker`` (what a crafted file could run)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_a_crafted_pickle_in_a_checkpoint_is_not_executed(tmp_path, synth, monkeypatch):
    common = ["trainer.max_epochs=1", "module.pretrain_epochs=0", "export=false"]
    run(tiny_cfg(tmp_path, synth, *common))
    ck = torch.load(tmp_path / "ck" / "last.ckpt", weights_only=True)
    marker = tmp_path / "payload-ran"
    crafted = tmp_path / "crafted.ckpt"
    torch.save({**ck, "payload": _Payload(marker)}, crafted)
    with pytest.raises(
        CheckpointError, match=r"crafted.ckpt' holds more than tensors and plain values \(io.open\): refused"
    ) as e:
        run(tiny_cfg(tmp_path, synth, *common, f"ckpt_path={crafted}"))
    assert "\n" not in str(e.value) and not marker.exists()
    # Lightning's own resume reads it as data too (cslstm/train.py passes weights_only=True to fit)
    monkeypatch.setattr("cslstm.train.check_resume", lambda path, module: None)
    with pytest.raises(Exception, match="Weights only load failed"):
        run(tiny_cfg(tmp_path, synth, *common, f"ckpt_path={crafted}"))
    assert not marker.exists()
    torch.load(crafted, weights_only=False)  # the payload is real: a plain pickle load runs it
    assert marker.exists()


@pytest.mark.parametrize("epochs", ["0", "-1", "1.5"])
def test_max_epochs_below_one_is_refused_before_the_data_is_read(tmp_path, epochs):
    from cslstm.train import TrainConfigError

    with pytest.raises(
        TrainConfigError, match=f"trainer.max_epochs must be a whole number >= 1, got {epochs}"
    ):
        run(tiny_cfg(tmp_path, tmp_path / "no-data-needed", f"trainer.max_epochs={epochs}"))


def test_unwritable_outputs_are_refused_before_training(tmp_path, synth, readonly_dir):
    from cslstm.train import TrainConfigError

    (tmp_path / "file").write_text("x")
    for override, message in (
        (f"export_path={readonly_dir / 'cslstm.pt'}", "export_path .*: its folder .* is not writable"),
        (
            f"export_path={tmp_path / 'file' / 'cslstm.pt'}",
            "export_path .*: its folder .*file' exists and is not a directory",
        ),
        (f"ckpt_dir={readonly_dir / 'ck'}", "ckpt_dir .* is not writable"),
        (f"log_dir={tmp_path / 'file'}", "log_dir .* exists and is not a directory"),
        (f"export_path={tmp_path / 'cslstm.ts'}", "export_path .* must end in .pt"),
    ):
        with pytest.raises(TrainConfigError, match=message):
            run(tiny_cfg(tmp_path / "t", synth, override))
    assert not (tmp_path / "t").exists()  # nothing trained, nothing written


def test_the_cli_refuses_bad_training_values_in_one_line(tmp_path, synth, readonly_dir):
    for override, message in (
        ("trainer.max_epochs=0", "error: trainer.max_epochs must be a whole number >= 1, got 0"),
        (f"export_path={readonly_dir / 'cslstm.pt'}", "is not writable"),
    ):
        proc = subprocess.run(
            [
                sys.executable,
                "cslstm/train.py",
                f"data.root={synth}",
                f"ckpt_dir={tmp_path / 'ck'}",
                override,
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode != 0 and len(lines) == 1 and message in lines[0], proc.stderr[-2000:]
        assert not (tmp_path / "ck").exists()


def test_an_existing_export_is_kept_unless_the_new_model_beats_frozen_time(tmp_path, synth, capsys):
    from cslstm.train import candidate_path, export_model

    pt = tmp_path / "ck" / "cslstm.pt"
    pt.parent.mkdir(parents=True)
    pt.write_bytes(b"the bundled model")  # an existing export
    pt.with_suffix(".json").write_text("{}")
    common = ["trainer.max_epochs=1", "module.pretrain_epochs=0", "trainer.limit_train_batches=1"]
    side = run(tiny_cfg(tmp_path, synth, *common))
    out = capsys.readouterr().out
    # one training batch: not better than frozen time on the validation split
    assert f"kept {pt}: the new model is not better than frozen time on validation" in out
    assert pt.read_bytes() == b"the bundled model" and pt.with_suffix(".json").read_text() == "{}"
    cand = candidate_path(pt)
    assert cand.name == "cslstm.candidate.pt" and ex_load(cand)["training"] == side["training"]
    # the rule itself, on made-up validation tables
    net = ex_model(cand)
    cfg = tiny_cfg(tmp_path, synth)
    better = {"horizons_s": [1, 5], "rmse_m": {"cslstm": [0.1, 1.0], "frozen_time": [0.2, 2.0]}}
    worse_at_1s = {"horizons_s": [1, 5], "rmse_m": {"cslstm": [0.3, 1.0], "frozen_time": [0.2, 2.0]}}
    assert export_model(cfg, net, side, worse_at_1s)[0] == cand
    assert export_model(cfg, net, side, better)[0] == pt and ex_load(pt)["training"] == side["training"]
    pt.write_bytes(b"the bundled model")
    forced = tiny_cfg(tmp_path, synth, "export_only_if_better=false")
    assert export_model(forced, net, side, worse_at_1s)[0] == pt and pt.read_bytes() != b"the bundled model"


def ex_load(path: Path) -> dict:
    from cslstm.export import load

    return load(path)[1]


def ex_model(path: Path):
    """The eager CS-LSTM of an export (its TorchScript module scripts again as it is)."""
    from cslstm.export import load

    return load(path)[0]


def test_maneuver_class_weights_weigh_the_cross_entropy_as_stated(synth):
    from cslstm.module import class_weights, training_loss

    ds = TrajectoryBatches(load_split(synth, "train"), Windows(30, 50, 2), 49)
    torch.manual_seed(0)
    net = CSLSTM(cells=49, hist_len=16, fut_len=25, d_s=2, encoder_size=16, decoder_size=16)
    b = ds[np.arange(64)]
    b["lat"][:4] = torch.tensor([1, 1, 2, 2])  # every lateral class present in the batch
    # balanced: n / (k n_c), each class the same total weight
    w = class_weights("balanced", [90, 8, 2], "lat")
    torch.testing.assert_close(w, torch.tensor([100 / 270, 100 / 24, 100 / 6]))
    assert class_weights(None, [90, 8, 2], "lat") is None
    torch.testing.assert_close(class_weights([1, 2, 3], [90, 8, 2], "lat"), torch.tensor([1.0, 2.0, 3.0]))
    # the loss's cross-entropy is the weighted mean sum_i w_yi CE_i / sum_i w_yi of each head
    lat_w, lon_w = torch.tensor([1.0, 10.0, 20.0]), torch.tensor([1.0, 5.0])
    torch.manual_seed(1)
    plain = training_loss(net, b, pretraining=False, mean_loss="mse")
    torch.manual_seed(1)
    weighted = training_loss(net, b, False, "mse", lat_weight=lat_w, lon_weight=lon_w)
    _, lat_logit, lon_logit = net.teacher_forced(
        b["hist"],
        b["nbrs"],
        b["nbr_batch"],
        b["nbr_cell"],
        F.one_hot(b["lat"], 3).float(),
        F.one_hot(b["lon"], 2).float(),
    )

    def weighted_mean(logit, y, wc):
        ce = F.cross_entropy(logit, y, reduction="none")
        return (wc[y] * ce).sum() / wc[y].sum()

    expected = weighted_mean(lat_logit, b["lat"], lat_w) + weighted_mean(lon_logit, b["lon"], lon_w)
    torch.testing.assert_close(weighted["ce"], expected)
    assert not torch.isclose(weighted["ce"], plain["ce"])
    torch.testing.assert_close(weighted["mse"], plain["mse"])  # the trajectory fit is untouched
    torch.testing.assert_close(weighted["loss"] - weighted["ce"], plain["loss"] - plain["ce"])
    for bad, match in (("often", "unknown"), ([1, 2], "give 3 finite weights"), ([1, 0, 1], "> 0")):
        with pytest.raises(ValueError, match=match):
            class_weights(bad, [90, 8, 2], "lat")
    with pytest.raises(ValueError, match="every class"):
        class_weights("balanced", [90, 0, 2], "lat")


def test_balanced_class_weights_come_from_the_training_split_and_reach_the_sidecar(tmp_path, synth):
    side = run(
        tiny_cfg(
            tmp_path,
            synth,
            "trainer.max_epochs=2",
            "module.pretrain_epochs=1",
            "module.lat_class_weights=balanced",
            "module.lon_class_weights=[1,4]",
        )
    )
    assert side["training"]["lat_class_weights"] == "balanced"
    assert side["training"]["lon_class_weights"] == [1.0, 4.0]
