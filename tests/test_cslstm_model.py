"""CS-LSTM model: social tensor placement, the fast paths against the literal reference computation,
the Gaussian NLL by hand, TorchScript export / reload."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import ROOT
from torch import nn

from cslstm import export as ex
from cslstm.data import TrajectoryBatches, Windows
from cslstm.model import (
    CSLSTM,
    bivariate_nll,
    history_offsets,
    masked_nll,
    mixture_nll,
    soc_embedding_size,
)
from datagen.dataset import SplitData, Tracks
from datagen.grid import GridSpec, social_grid

TINY = dict(
    input_embedding_size=8,
    encoder_size=16,
    decoder_size=16,
    soc_conv_depth=8,
    conv_3x1_depth=4,
    dyn_embedding_size=8,
)


def tiny(cells=13, **kw) -> CSLSTM:
    torch.manual_seed(0)
    return CSLSTM(cells=cells, hist_len=16, fut_len=25, d_s=2, **{**TINY, **kw}).eval()


def inputs(b=3, n=5, cells=13, seed=0):
    g = torch.Generator().manual_seed(seed)
    hist = torch.cumsum(torch.randn(16, b, 2, generator=g), 0)
    nbrs = torch.cumsum(torch.randn(16, n, 2, generator=g), 0)
    nb = torch.randint(0, b, (n,), generator=g)
    cell = torch.randint(0, 3 * cells, (n,), generator=g)
    return hist, nbrs, nb, cell


def test_embedding_sizes_match_the_reference():
    assert soc_embedding_size(13, 16) == 80  # reference NGSIM: (((13 - 4) + 1) // 2) * 16
    assert soc_embedding_size(49, 16) == 368
    net = CSLSTM(cells=49)
    assert net.dec_lstm.input_size == 368 + 32 + 3 + 2
    assert net.soc_conv.weight.shape == (64, 64, 3, 3) and net.conv_3x1.weight.shape == (16, 64, 3, 1)


def test_social_tensor_places_each_neighbour_at_its_cell():
    net = tiny()
    enc = torch.randn(4, 16)
    nb = torch.tensor([0, 0, 1, 2])
    cell = torch.tensor([0, 13 + 6, 26 + 12, 5])  # left lane rear, own lane centre... right lane front
    soc = net.social_tensor(enc, nb, cell, 3)
    assert soc.shape == (3, 16, 13, 3)
    for k in range(4):
        assert torch.equal(soc[nb[k], :, cell[k] % 13, cell[k] // 13], enc[k])
    assert int((soc.abs().sum(1) > 0).sum()) == 4


def test_sparse_social_conv_equals_the_dense_convolution():
    net = tiny(cells=49)
    # 40 distinct (target, cell) slots: the social tensor holds one neighbour per cell, as the grid does
    slot = torch.randperm(7 * 147, generator=torch.Generator().manual_seed(0))[:40]
    nb, cell = slot // 147, slot % 147
    enc = torch.randn(40, 16)
    dense = net.soc_conv(net.social_tensor(enc, nb, cell, 7))
    sparse = net.social_conv(enc, nb, cell, 7)
    assert sparse.shape == dense.shape == (7, 8, 47, 1)
    torch.testing.assert_close(sparse, dense, atol=1e-5, rtol=1e-5)
    # no neighbours at all: the bias only
    empty = net.social_conv(
        torch.zeros(0, 16), torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long), 2
    )
    torch.testing.assert_close(empty, net.soc_conv(torch.zeros(2, 16, 49, 3)))


def test_decoder_equals_nn_lstm_on_the_repeated_encoding():
    """The reference feeds enc (+ maneuver one-hots) at every step through nn.LSTM; the precomputed
    input projection must give the same states."""
    net = tiny(residual_cv=False)
    enc = torch.randn(4, net.enc_dim)
    lat = torch.eye(3)[[0, 1, 2, 0]]
    lon = torch.eye(2)[[0, 1, 1, 0]]
    x = torch.cat([enc, lat, lon], 1)
    h_ref, _ = net.dec_lstm(x.repeat(net.fut_len, 1, 1))
    y = net.op(h_ref)
    ours = net.decode(enc, lat, lon, torch.zeros(16, 4, 2))
    torch.testing.assert_close(ours[..., 0:2], y[..., 0:2] * net.output_scale, atol=1e-5, rtol=1e-5)
    modes = net.decode_modes(enc, torch.arange(6), torch.zeros(16, 4, 2))
    for m in range(6):
        one = net.decode(enc, torch.eye(3)[[m % 3] * 4], torch.eye(2)[[m // 3] * 4], torch.zeros(16, 4, 2))
        torch.testing.assert_close(modes[m], one, atol=1e-5, rtol=1e-5)


def test_residual_output_adds_constant_velocity():
    net = tiny(residual_cv=True)
    hist, nbrs, nb, cell = inputs()
    hist = hist - hist[-1]
    fut_res, _, _ = net(hist, nbrs, nb, cell)
    net.residual_cv = False
    fut_abs, _, _ = net(hist, nbrs, nb, cell)
    vel = hist[-1] - hist[-2]
    steps = torch.arange(1, 26, dtype=torch.float32).view(-1, 1, 1)
    torch.testing.assert_close(fut_res[..., :2], fut_abs[..., :2] + steps * vel, atol=1e-4, rtol=1e-5)


def test_history_layout_keeps_the_last_step_at_full_rate():
    assert history_offsets(30, 2, 2) == list(range(-30, 1, 2))  # the reference: every d_s up to now
    assert history_offsets(30, 2, 1) == [*range(-29, 0, 2), 0]  # ..., t - 3, t - 1, t
    assert len(history_offsets(30, 5, 1)) == 7 and history_offsets(30, 5, 1)[-3:] == [-6, -1, 0]
    np.testing.assert_array_equal(Windows(30, 50, 2, last_step=1).hist_offsets, history_offsets(30, 2, 1))
    with pytest.raises(ValueError, match="last_step"):
        Windows(30, 50, 2, last_step=3)


def test_residual_base_is_the_last_full_rate_velocity():
    """With last_step = 1 the constant-velocity base is the last 0.1 s displacement times the frames ahead:
    a target braking at 4 m/s^2 gets the velocity of now - 0.05 s, not of now - 0.1 s (d_s = 2)."""
    net = tiny(residual_cv=True, last_step=1)
    frames = torch.tensor(history_offsets(30, 2, 1), dtype=torch.float32)
    t = frames * 0.1
    lon = 25.0 * t - 0.5 * 4.0 * t * t  # braking at 4 m/s^2, 25 m/s now
    hist = torch.stack([torch.zeros_like(lon), lon], 1).unsqueeze(1)
    nbrs, nb, cell = torch.zeros(16, 0, 2), torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long)
    fut_res, _, _ = net(hist, nbrs, nb, cell)
    net.residual_cv = False
    fut_abs, _, _ = net(hist, nbrs, nb, cell)
    per_frame = hist[-1, 0] - hist[-2, 0]  # over the last 0.1 s
    assert float(per_frame[1]) == pytest.approx(2.5 + 0.02, abs=1e-5)  # 25.2 m/s, 0.05 s ago
    frames_ahead = torch.arange(2, 51, 2, dtype=torch.float32).view(-1, 1)
    torch.testing.assert_close(
        fut_res[:, 0, :2], fut_abs[:, 0, :2] + frames_ahead * per_frame, atol=1e-4, rtol=1e-5
    )


def test_unobserved_history_points_are_padded_and_flagged():
    net = tiny(velocity_input=True, history_mask=True)
    assert net.ip_emb.in_features == 5
    hist, nbrs, nb, cell = inputs()
    part = hist.clone()
    part[:10, 1] = float("nan")  # target 1 observed for the last 6 points only
    pn = nbrs.clone()
    pn[:4, 2] = float("nan")
    seen = []
    hook = net.ip_emb.register_forward_hook(lambda m, args, out: seen.append(args[0]))
    with torch.no_grad():
        out = net(part, pn, nb, cell)
    hook.remove()
    assert all(torch.isfinite(o).all() for o in out)
    x = seen[0]  # (T, B + N, 5): positions, displacements, observed flag
    torch.testing.assert_close(x[:10, 1, :2], (hist[10, 1] / net.input_scale).expand(10, 2))
    assert torch.all(x[:11, 1, 2:4] == 0)  # no motion in the padding, nor into the first observed point
    torch.testing.assert_close(x[:, 1, 4], (torch.arange(16) >= 10).float())
    torch.testing.assert_close(x[:, 3 + 2, 4], (torch.arange(16) >= 4).float())
    assert torch.all(x[:, 0, 4] == 1)
    # padding = the earliest observed position: the same as feeding it by hand
    by_hand = part.clone()
    by_hand[:10, 1] = hist[10, 1]
    bn = pn.clone()
    bn[:4, 2] = nbrs[4, 2]
    seen.clear()
    hook = net.ip_emb.register_forward_hook(lambda m, args, out: seen.append(args[0]))
    with torch.no_grad():
        net(by_hand, bn, nb, cell)
    hook.remove()
    torch.testing.assert_close(seen[0][..., :4], x[..., :4])
    # and the TorchScript export pads alike
    with torch.no_grad():
        torch.testing.assert_close(ex.script(net)(part, pn, nb, cell)[0], out[0])


def test_bivariate_nll_against_the_closed_form():
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(0)
    for _ in range(10):
        mu = rng.normal(size=2)
        sx, sy = rng.uniform(0.2, 3.0, size=2)
        rho = rng.uniform(-0.9, 0.9)
        x = rng.normal(size=2) * 2
        cov = [[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]]
        want = -multivariate_normal(mean=mu, cov=cov).logpdf(x)
        pred = torch.tensor([mu[0], mu[1], sx, sy, rho], dtype=torch.float64)
        got = bivariate_nll(pred, torch.tensor(x))
        assert math.isclose(float(got), want, rel_tol=1e-9, abs_tol=1e-9)


def test_beta_nll_gives_the_means_the_squared_error_gradient():
    """beta = 1 with rho = 0 and sigma_x = sigma_y = s: d(NLL * s^2)/d mu = -(y - mu), as MSE/2 has."""
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(6, 4, 2, generator=g, dtype=torch.float64, requires_grad=True)
    s = torch.rand(6, 4, 1, generator=g, dtype=torch.float64) * 3 + 0.1
    pred = torch.cat([mu, s, s, torch.zeros(6, 4, 1, dtype=torch.float64)], dim=2)
    fut = torch.randn(6, 4, 2, generator=g, dtype=torch.float64)
    mask = (torch.rand(6, 4, generator=g) > 0.3).double()
    loss = masked_nll(pred, fut, mask, beta=1.0)
    (grad,) = torch.autograd.grad(loss, mu)
    torch.testing.assert_close(grad, -(fut - mu.detach()) * mask.unsqueeze(-1) / mask.sum())
    weighted = (bivariate_nll(pred, fut) * (s[..., 0] ** 2) * mask).sum() / mask.sum()
    torch.testing.assert_close(loss, weighted)
    torch.testing.assert_close(
        masked_nll(pred, fut, mask), (bivariate_nll(pred, fut) * mask).sum() / mask.sum()
    )


def test_velocity_input_feeds_positions_and_step_displacements():
    net = CSLSTM(
        cells=13,
        hist_len=16,
        fut_len=25,
        d_s=2,
        velocity_input=True,
        input_scale=(2.0, 40.0),
        velocity_scale=(0.1, 5.0),
        **TINY,
    ).eval()
    assert net.ip_emb.in_features == 4
    hist, nbrs, nb, cell = inputs()
    seen = []
    hook = net.ip_emb.register_forward_hook(lambda m, args, out: seen.append(args[0]))
    with torch.no_grad():
        net(hist, nbrs, nb, cell)
    hook.remove()
    pos = torch.cat([hist, nbrs], 1)
    d = pos[1:] - pos[:-1]
    want = torch.cat([pos / torch.tensor([2.0, 40.0]), torch.cat([d[:1], d]) / torch.tensor([0.1, 5.0])], 2)
    torch.testing.assert_close(seen[0], want)
    # and it scripts / reloads like the reference model
    scripted = ex.script(net)
    with torch.no_grad():
        torch.testing.assert_close(scripted(hist, nbrs, nb, cell)[0], net(hist, nbrs, nb, cell)[0])


def test_mixture_nll_is_the_log_of_the_weighted_density_sum():
    from scipy.stats import multivariate_normal

    torch.manual_seed(1)
    modes = torch.cat(
        [torch.randn(6, 1, 1, 2), torch.rand(6, 1, 1, 2) + 0.5, torch.rand(6, 1, 1, 1) - 0.5], -1
    ).double()
    lat = torch.softmax(torch.randn(1, 3), 1).double()
    lon = torch.softmax(torch.randn(1, 2), 1).double()
    fut = torch.randn(1, 1, 2).double()
    dens = 0.0
    for m in range(6):
        mx, my, sx, sy, r = modes[m, 0, 0].tolist()
        cov = [[sx * sx, r * sx * sy], [r * sx * sy, sy * sy]]
        dens += float(lat[0, m % 3] * lon[0, m // 3]) * multivariate_normal([mx, my], cov).pdf(
            fut[0, 0].numpy()
        )
    assert math.isclose(float(mixture_nll(modes, lat, lon, fut)), -math.log(dens), rel_tol=1e-9)


def _split_with_neighbours() -> SplitData:
    """Target 1 in lane 1 at 100 m/s... a left neighbour 9 m ahead, a right one 20 m behind, one neighbour
    with too short a history, and one named neighbour whose rows belong to another split (track only)."""
    frames = np.arange(0, 60)
    spec = GridSpec()
    tracks = {}

    def add(veh, lane, y0, first=0):
        f = frames[first:]
        lat = -8.0 + 3.2 * lane + np.zeros(len(f))
        tracks[(1, veh)] = np.vstack([f, lat, y0 + 25.0 * f / 10.0])
        return lat

    add(1, 1, 100.0)
    add(2, 2, 109.0)  # left (SUMO lane index grows to the left), +9 m: cell 24 + 2
    add(3, 0, 80.0)  # right, -20 m: cell 24 - 4 (round(-4.44))
    add(4, 1, 130.0, first=20)  # own lane, +30 m, only 20 frames of history at frame 40
    add(5, 2, 60.0)  # left, -40 m: named in the grid, its rows are in another split
    t = 40
    lane = np.array([1, 2, 0, 1, 2])
    pos = np.array([tracks[(1, v)][2, t - (20 if v == 4 else 0)] for v in range(1, 6)])
    grid = social_grid(lane, pos, np.arange(1, 6), spec, targets=np.array([0]))
    row = np.concatenate([[1, 1, t, -4.8, pos[0], 1, 1, 1], grid[0]]).astype(np.float64)
    return SplitData(row[None, :], Tracks.from_dict(tracks))


def test_neighbours_land_where_the_grid_says():
    split = _split_with_neighbours()
    grid = split.traj[0, 8:].astype(int)
    assert (
        grid[0 * 49 + 26] == 2
        and grid[2 * 49 + 20] == 3
        and grid[1 * 49 + 31] == 4
        and grid[0 * 49 + 15] == 5
    )
    ds = TrajectoryBatches(split, Windows(30, 50, 2), 49)
    assert ds.index.n_short_nbrs == 1  # vehicle 4: only 20 frames of history
    b = ds[np.array([0])]
    assert sorted(b["nbr_cell"].tolist()) == [15, 26, 2 * 49 + 20]
    assert b["hist"].shape == (16, 1, 2) and b["fut"].shape == (25, 1, 2)
    by_cell = {int(c): k for k, c in enumerate(b["nbr_cell"])}
    # neighbour histories are relative to the target's current position
    torch.testing.assert_close(b["nbrs"][-1, by_cell[26]], torch.tensor([3.2, 9.0]))
    torch.testing.assert_close(b["nbrs"][0, by_cell[98 + 20]], torch.tensor([-3.2, -20.0 - 75.0]))
    torch.testing.assert_close(b["hist"][0, 0], torch.tensor([0.0, -75.0]))
    torch.testing.assert_close(b["fut"][8, 0], torch.tensor([0.0, 45.0]))  # t + 18 frames at 25 m/s
    assert float(b["fut"][9:].abs().sum()) == 0.0
    assert b["fut_mask"][:, 0].sum() == 9  # track ends at frame 59: t + 2 .. t + 18
    net = tiny(cells=49)
    enc = torch.randn(3, 16)
    soc = net.social_tensor(enc, b["nbr_batch"], b["nbr_cell"], 1)
    assert torch.equal(soc[0, :, 26, 0], enc[by_cell[26]])  # left lane = column 0
    assert torch.equal(soc[0, :, 20, 2], enc[by_cell[118]])  # right lane = column 2
    assert torch.equal(soc[0, :, 15, 0], enc[by_cell[15]])


def test_torchscript_export_and_reload_give_the_eager_outputs(tmp_path):
    net = tiny()
    path = ex.export(
        net,
        tmp_path / "m.pt",
        {
            "grid": {"cells": 13, "cell_length": 15.0, "lanes": 3, "left_step": -1},
            "t_h": 30,
            "t_f": 50,
            "d_s": 2,
            "frame_rate_hz": 10.0,
            "units": {"length": "ft"},
            "model": {},
        },
    )
    model, meta = ex.load(path)
    assert meta["format"] == ex.SIDECAR_FORMAT
    hist, nbrs, nb, cell = inputs()
    with torch.no_grad():
        for a, b in zip(model(hist, nbrs, nb, cell), net(hist, nbrs, nb, cell), strict=True):
            torch.testing.assert_close(a, b)
        for a, b in zip(
            model.predict_modes(hist, nbrs, nb, cell), net.predict_modes(hist, nbrs, nb, cell), strict=True
        ):
            torch.testing.assert_close(a, b)
        # no neighbours at all
        e = torch.zeros(16, 0, 2), torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long)
        torch.testing.assert_close(model(hist, *e)[0], net(hist, *e)[0])


def test_exported_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(ex.CheckpointError, match="missing checkpoint .*nope.pt"):
        ex.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ex.CheckpointError, match="corrupt checkpoint .*bad.pt"):
        ex.load(bad)
    side = {
        "grid": {"cells": 13, "cell_length": 15.0, "lanes": 3, "left_step": -1},
        "t_h": 30,
        "t_f": 50,
        "d_s": 2,
        "frame_rate_hz": 10.0,
        "units": {"length": "ft"},
        "model": {},
    }
    bad.with_suffix(".json").write_text(json.dumps({"format": ex.SIDECAR_FORMAT, **side}))
    with pytest.raises(ex.CheckpointError, match="corrupt checkpoint .*bad.pt"):
        ex.load(bad)
    path = ex.export(tiny(), tmp_path / "m.pt", side)
    path.with_suffix(".json").unlink()  # the embedded sidecar is enough
    assert ex.load(path)[1]["grid"]["cells"] == 13
    ex.embed_sidecar(path)  # writes the readable copy again
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["grid"]["cells"] = 49  # a readable copy of another shape than the model
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(
        ex.CheckpointError, match=r"m.json' disagrees with the one embedded in .*m.pt' \(grid\)"
    ):
        ex.load(path)
    path.with_suffix(".json").write_text("{")
    with pytest.raises(ex.CheckpointError, match="corrupt sidecar"):
        ex.load(path)
    for e in (ex.CheckpointError("x"),):
        assert isinstance(e, ValueError)


def test_the_grid_is_checked_against_the_model_itself(tmp_path):
    """A 13-cell model with a 49-cell sidecar embedded (written past export's own check) is refused from
    the model's recorded size, before anything runs; export refuses to write such a pair at all."""
    side = {
        "format": ex.SIDECAR_FORMAT,
        "grid": {"cells": 49, "cell_length": 4.5, "lanes": 3, "left_step": 1},
        "t_h": 30,
        "t_f": 50,
        "d_s": 2,
        "frame_rate_hz": 10.0,
        "units": {"length": "m"},
        "model": {},
    }
    with pytest.raises(
        ex.CheckpointError, match="not exporting .*grid.cells is 49, the model's own cells is 13"
    ):
        ex.export(tiny(cells=13), tmp_path / "x.pt", side)
    assert not (tmp_path / "x.pt").exists()
    crafted = tmp_path / "crafted.pt"
    torch.jit.save(
        ex.script(tiny(cells=13)), str(crafted), _extra_files={ex.EMBEDDED_SIDECAR: json.dumps(side)}
    )
    with pytest.raises(ex.CheckpointError, match=r"crafted.pt' contradicts its sidecar: .*grid.cells is 49"):
        ex.load(crafted)


def test_an_export_without_embedded_sidecar_is_refused_then_embedded_unchanged(tmp_path):
    net = tiny()
    old = tmp_path / "old.pt"
    torch.jit.save(ex.script(net), str(old))  # a TorchScript file with only the readable copy beside it
    side = {
        "format": ex.SIDECAR_FORMAT,
        "grid": {"cells": 13, "cell_length": 15.0, "lanes": 3, "left_step": -1},
        "t_h": 30,
        "t_f": 50,
        "d_s": 2,
        "frame_rate_hz": 10.0,
        "units": {"length": "ft"},
        "model": {},
    }
    old.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(ex.CheckpointError, match="carries no embedded sidecar: .*python -m cslstm.export"):
        ex.load(old)
    before = torch.jit.load(str(old))
    proc = subprocess.run(
        [sys.executable, "-m", "cslstm.export", str(old)], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode == 0 and "embedded" in proc.stdout, proc.stderr
    model, meta = ex.load(old)
    assert meta == side
    for (k, a), (_, b) in zip(before.named_parameters(), model.named_parameters(), strict=True):
        assert torch.equal(a, b), k
    hist, nbrs, nb, cell = inputs()
    with torch.no_grad():
        for a, b in zip(model(hist, nbrs, nb, cell), before(hist, nbrs, nb, cell), strict=True):
            assert torch.equal(a, b)


def test_the_bundled_checkpoint_carries_its_sidecar():
    model, meta = ex.load(ROOT / "checkpoints" / "cslstm.pt")
    assert meta == json.loads((ROOT / "checkpoints" / "cslstm.json").read_text())
    assert (model.cells, model.hist_len, model.fut_len) == (meta["grid"]["cells"], 16, 25)


def test_bare_lstm_layers_keep_reference_names():
    net = CSLSTM()
    names = {n for n, _ in net.named_parameters()}
    for k in (
        "ip_emb.weight",
        "enc_lstm.weight_ih_l0",
        "dyn_emb.weight",
        "soc_conv.weight",
        "conv_3x1.weight",
        "dec_lstm.weight_hh_l0",
        "op.weight",
        "op_lat.weight",
        "op_lon.weight",
    ):
        assert k in names
    assert isinstance(net.enc_lstm, nn.LSTM)
