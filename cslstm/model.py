"""CS-LSTM: LSTM encoder-decoder with convolutional social pooling (Deo & Trivedi, CVPRW 2018).

The plain ``nn.Module`` (TorchScript-able, no Lightning): the training loop is :mod:`cslstm.module`.

Architecture (the reference code's layer names and sizes; every size is config, conf/model/cslstm.yaml):

- ``ip_emb`` Linear(2 -> 32) + LeakyReLU(0.1), then the shared ``enc_lstm`` LSTM(32 -> 64) over the
  history of the target and of every neighbour in its grid (one call for all of them);
- the social tensor ``(B, 64, cells, 3)``: each neighbour's encoding at its grid cell, zeros elsewhere;
  ``soc_conv`` Conv2d(64 -> 64, 3x3) -> LeakyReLU -> ``conv_3x1`` Conv2d(64 -> 16, 3x1) -> LeakyReLU ->
  ``soc_maxpool`` MaxPool2d((2, 1), padding (1, 0)), flattened (16 x 23 = 368 for 49 cells);
- ``dyn_emb`` Linear(64 -> 32) + LeakyReLU of the target's own encoding;
- maneuver heads ``op_lat`` (3) and ``op_lon`` (2) on the concatenated encoding;
- ``dec_lstm`` LSTM(368 + 32 + 3 + 2 -> 128), fed the same encoding + maneuver one-hots at every future
  step, and ``op`` Linear(128 -> 5): a bivariate Gaussian (mu_x, mu_y, sigma_x, sigma_y, rho) per step.

Two implementation choices make it faster than the reference on a CPU (tests/bench/bench_train.py), with the same
mathematics (tests/test_cslstm_model.py checks both against the literal construction):

- the 3x3 convolution over the (mostly empty) social tensor is computed from the neighbours only:
  a neighbour at cell ``c`` of lane ``l`` adds ``W[:, :, dh, l] @ enc`` to output row ``c - dh``;
- the decoder's input is constant over the horizon, so its input projection is computed once
  (once per sample, plus a per-maneuver column at evaluation) instead of at every step.

Conventions: tensors are time-first like the reference: ``hist (T_h, B, 2)``, ``nbrs (T_h, N, 2)``,
positions ``[localX (lateral), localY (longitudinal)]`` in the dataset's units, relative to the
target's current position (the last history point is ``(0, 0)`` for the target). ``nbr_batch (N,)``
says which target each neighbour belongs to and ``nbr_cell (N,)`` its flat grid index
(``datagen.grid`` layout: lane-major [left | own | right], cells behind -> ahead). Normalisation
(``input_scale``, ``output_scale``) is applied inside, so inputs and outputs are in dataset units.
Mode ``m`` of the 6 maneuver modes is ``lon * 3 + lat`` (lat: keep, left, right; lon: normal, braking).

Project choices, each a switch back to the reference (why: docs/training.md, Choices beyond the
reference): ``residual_cv`` (the decoder's means are offsets from the constant-velocity extrapolation of
the target's last two history points); ``last_step`` (the frames between the last two history points;
:func:`history_offsets` is the layout, used by the data module and the closed loop's predictor alike);
partial histories (an unobserved history point is NaN; the model pads it with the earliest observed
position, :meth:`CSLSTM.fill_history`, and with ``history_mask`` flags it to the encoder); and
``velocity_input`` (the input embedding also sees each history step's displacement, scaled by
``velocity_scale``; the TorchScript interface is unchanged, the model differences its own inputs).
"""

from __future__ import annotations

import math
from typing import List, Tuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F


def history_offsets(t_h: int, d_s: int, last_step: int) -> List[int]:
    """Frame offsets (oldest first, ending with 0 = now) of the ``t_h // d_s + 1`` history points: ``0``,
    ``-last_step``, then every ``d_s`` frames further back (``last_step = d_s``: the reference's
    ``-t_h .. 0`` every ``d_s``)."""
    n = t_h // d_s + 1
    return [-(last_step + d_s * k) for k in range(n - 2, -1, -1)] + [0]


def soc_embedding_size(cells: int, conv_3x1_depth: int) -> int:
    """Flattened size after conv 3x3 -> conv 3x1 -> max-pool (2, 1) with padding (1, 0)."""
    rows = cells - 4
    return ((rows + 2 - 2) // 2 + 1) * conv_3x1_depth


class CSLSTM(nn.Module):
    def __init__(
        self,
        cells: int = 49,
        lanes: int = 3,
        hist_len: int = 16,
        fut_len: int = 25,
        d_s: int = 2,
        input_embedding_size: int = 32,
        encoder_size: int = 64,
        decoder_size: int = 128,
        soc_conv_depth: int = 64,
        conv_3x1_depth: int = 16,
        dyn_embedding_size: int = 32,
        num_lat_classes: int = 3,
        num_lon_classes: int = 2,
        sigma_min: float = 0.0,
        rho_max: float = 0.99,
        residual_cv: bool = True,
        velocity_input: bool = False,
        last_step: int = 0,
        history_mask: bool = False,
        input_scale: Tuple[float, float] = (1.0, 1.0),
        output_scale: Tuple[float, float] = (1.0, 1.0),
        velocity_scale: Tuple[float, float] = (1.0, 1.0),
    ) -> None:
        super().__init__()
        if lanes != 3:
            raise ValueError(
                f"CS-LSTM needs a 3-lane grid (the 3x3 convolution spans the lanes), got {lanes}"
            )
        if cells < 5:
            raise ValueError(f"CS-LSTM needs at least 5 grid cells per lane, got {cells}")
        self.cells = cells
        self.lanes = lanes
        self.hist_len = hist_len
        self.fut_len = fut_len
        self.d_s = d_s
        self.encoder_size = encoder_size
        self.decoder_size = decoder_size
        self.soc_conv_depth = soc_conv_depth
        self.num_lat_classes = num_lat_classes
        self.num_lon_classes = num_lon_classes
        self.num_modes = num_lat_classes * num_lon_classes
        self.sigma_min = float(sigma_min)
        self.rho_max = float(rho_max)
        self.residual_cv = bool(residual_cv)
        self.velocity_input = bool(velocity_input)
        self.last_step = int(last_step) if last_step else d_s  # 0: the reference's layout, d_s
        if not 1 <= self.last_step <= d_s:
            raise ValueError(f"CS-LSTM: last_step must be 1 .. d_s={d_s} frames, got {last_step}")
        self.history_mask = bool(history_mask)
        self.soc_embedding_size = soc_embedding_size(cells, conv_3x1_depth)
        self.enc_dim = self.soc_embedding_size + dyn_embedding_size

        self.ip_emb = nn.Linear(
            2 + (2 if self.velocity_input else 0) + (1 if self.history_mask else 0), input_embedding_size
        )
        self.enc_lstm = nn.LSTM(input_embedding_size, encoder_size, 1)
        self.dyn_emb = nn.Linear(encoder_size, dyn_embedding_size)
        self.soc_conv = nn.Conv2d(encoder_size, soc_conv_depth, 3)
        self.conv_3x1 = nn.Conv2d(soc_conv_depth, conv_3x1_depth, (3, 1))
        self.soc_maxpool = nn.MaxPool2d((2, 1), padding=(1, 0))
        self.dec_lstm = nn.LSTM(self.enc_dim + num_lat_classes + num_lon_classes, decoder_size)
        self.op = nn.Linear(decoder_size, 5)
        self.op_lat = nn.Linear(self.enc_dim, num_lat_classes)
        self.op_lon = nn.Linear(self.enc_dim, num_lon_classes)
        self.register_buffer("input_scale", torch.tensor(list(input_scale), dtype=torch.float32))
        self.register_buffer("output_scale", torch.tensor(list(output_scale), dtype=torch.float32))
        self.register_buffer("velocity_scale", torch.tensor(list(velocity_scale), dtype=torch.float32))
        # Future step k (1-based) is k * d_s frames ahead; the history's last step is last_step frames long.
        self.register_buffer(
            "fut_steps",
            (torch.arange(1, fut_len + 1, dtype=torch.float32) * (d_s / self.last_step)).view(fut_len, 1, 1),
        )

    # ------------------------------------------------------------------------------------ encoder
    def encode(
        self, hist: Tensor, nbrs: Tensor, nbr_batch: Tensor, nbr_cell: Tensor
    ) -> Tuple[Tensor, Tensor, Tensor]:
        """Trajectory encodings ``(B, enc_dim)`` and the maneuver logits ``(B, 3)``, ``(B, 2)``."""
        b = hist.shape[1]
        pos, observed = self.fill_history(torch.cat([hist, nbrs], dim=1))
        x = pos / self.input_scale
        if self.velocity_input:
            # Per-step displacements beside the positions (project's choice, see the module docstring),
            # the last one (last_step frames) scaled to d_s frames like the others.
            d = pos[1:] - pos[:-1]
            if self.last_step != self.d_s:
                d = torch.cat([d[:-1], d[-1:] * (self.d_s / self.last_step)], dim=0)
            x = torch.cat([x, torch.cat([d[:1], d], dim=0) / self.velocity_scale], dim=2)
        if self.history_mask:
            x = torch.cat([x, observed.unsqueeze(2).to(x.dtype)], dim=2)
        _, (h, _) = self.enc_lstm(F.leaky_relu(self.ip_emb(x), 0.1))
        h = h[0]
        hist_enc = F.leaky_relu(self.dyn_emb(h[:b]), 0.1)
        soc = self.social_conv(h[b:], nbr_batch, nbr_cell, b)
        soc = self.soc_maxpool(F.leaky_relu(self.conv_3x1(F.leaky_relu(soc, 0.1)), 0.1))
        enc = torch.cat([soc.reshape(b, self.soc_embedding_size), hist_enc], dim=1)
        return enc, self.op_lat(enc), self.op_lon(enc)

    def fill_history(self, pos: Tensor) -> Tuple[Tensor, Tensor]:
        """Histories ``(T, N, 2)`` with NaN where unobserved -> (padded with each track's earliest observed
        position, observed flags ``(T, N)``); see the module docstring."""
        observed = torch.isfinite(pos).all(dim=2)
        if pos.shape[1] == 0 or bool(observed.all()):
            return pos, observed
        first = torch.argmax(observed.to(torch.int64), dim=0)  # earliest observed point of each track
        fill = pos[first, torch.arange(pos.shape[1], device=pos.device)]
        return torch.where(observed.unsqueeze(2), pos, fill.unsqueeze(0)), observed

    def social_conv(self, nbr_enc: Tensor, nbr_batch: Tensor, nbr_cell: Tensor, batch_size: int) -> Tensor:
        """``soc_conv`` applied to the social tensor, computed from the neighbours: ``(B, C_out, cells - 2, 1)``.

        Output row ``r`` sums ``W[:, :, dh, l] @ x[r + dh, l]`` over ``dh, l``; so a neighbour at cell ``c``
        of lane ``l`` adds ``W[:, :, dh, l] @ enc`` to row ``c - dh`` (rows outside ``[0, cells - 2)`` are
        cut). Rows are accumulated in a buffer padded by 2 on both sides, so no masking is needed."""
        w = self.soc_conv.weight  # (O, C, kh=3, kw=3)
        o = w.shape[0]
        rows = self.cells - 2
        padded = self.cells + 2
        out = torch.zeros(batch_size * padded, o, dtype=nbr_enc.dtype, device=nbr_enc.device)
        if nbr_enc.shape[0] > 0:
            lane = torch.div(nbr_cell, self.cells, rounding_mode="floor")
            cell = nbr_cell - lane * self.cells
            # (C, kw * kh * O): column block (l, dh) is W[:, :, dh, l]^T.
            wt = w.permute(1, 3, 2, 0).reshape(w.shape[1], 9 * o)
            proj = torch.mm(nbr_enc, wt).view(-1, 3, 3, o)
            contrib = proj[torch.arange(nbr_enc.shape[0], device=nbr_enc.device), lane]  # (N, dh, O)
            dh = torch.arange(3, device=nbr_enc.device)
            target = (nbr_batch * padded + 2).unsqueeze(1) + cell.unsqueeze(1) - dh.unsqueeze(0)  # (N, 3)
            out.index_add_(0, target.reshape(-1), contrib.reshape(-1, o))
        out = out.view(batch_size, padded, o)[:, 2 : 2 + rows]
        bias = self.soc_conv.bias
        if bias is not None:
            out = out + bias
        return out.permute(0, 2, 1).unsqueeze(3)

    def social_tensor(self, nbr_enc: Tensor, nbr_batch: Tensor, nbr_cell: Tensor, batch_size: int) -> Tensor:
        """The literal social tensor ``(B, C, cells, lanes)`` of the reference (for tests and inspection)."""
        lane = torch.div(nbr_cell, self.cells, rounding_mode="floor")
        cell = nbr_cell - lane * self.cells
        soc = torch.zeros(
            batch_size, nbr_enc.shape[1], self.cells, self.lanes, dtype=nbr_enc.dtype, device=nbr_enc.device
        )
        soc[nbr_batch, :, cell, lane] = nbr_enc
        return soc

    # ------------------------------------------------------------------------------------ decoder
    def _decode_gates(self, xw: Tensor) -> Tensor:
        """Run the decoder LSTM for ``fut_len`` steps from its precomputed input gates ``(B, 4H)``."""
        w_hh = self.dec_lstm.weight_hh_l0.t()
        hdim = self.decoder_size
        h = torch.zeros(xw.shape[0], hdim, dtype=xw.dtype, device=xw.device)
        c = torch.zeros_like(h)
        outs: List[Tensor] = []
        for t in range(self.fut_len):
            gates = xw if t == 0 else torch.addmm(xw, h, w_hh)
            s = torch.sigmoid(gates)
            g = torch.tanh(gates[:, 2 * hdim : 3 * hdim])
            c = s[:, hdim : 2 * hdim] * c + s[:, :hdim] * g
            h = s[:, 3 * hdim :] * torch.tanh(c)
            outs.append(h)
        return torch.stack(outs, 0)

    def _output(self, h_dec: Tensor, hist: Tensor, repeat: int) -> Tensor:
        """Bivariate Gaussian ``(T_f, repeat * B, 5)`` in dataset units from decoder states."""
        y = self.op(h_dec)
        mu = y[:, :, 0:2] * self.output_scale
        if self.residual_cv:
            vel = (hist[-1] - hist[-2]).repeat(repeat, 1)  # (repeat * B, 2), per last_step frames
            mu = mu + self.fut_steps * vel.unsqueeze(0)
        sigma = (torch.exp(y[:, :, 2:4]) + self.sigma_min) * self.output_scale
        rho = torch.tanh(y[:, :, 4:5]) * self.rho_max
        return torch.cat([mu, sigma, rho], dim=2)

    def _input_gates(self, enc: Tensor) -> Tensor:
        w_ih = self.dec_lstm.weight_ih_l0
        return torch.addmm(
            self.dec_lstm.bias_ih_l0 + self.dec_lstm.bias_hh_l0, enc, w_ih[:, : self.enc_dim].t()
        )

    def decode(self, enc: Tensor, lat_enc: Tensor, lon_enc: Tensor, hist: Tensor) -> Tensor:
        """Future ``(T_f, B, 5)`` for the given maneuver one-hots (teacher forcing)."""
        man = torch.cat([lat_enc, lon_enc], dim=1)
        xw = self._input_gates(enc) + torch.mm(man, self.dec_lstm.weight_ih_l0[:, self.enc_dim :].t())
        return self._output(self._decode_gates(xw), hist, 1)

    def decode_modes(self, enc: Tensor, modes: Tensor, hist: Tensor) -> Tensor:
        """Futures of maneuver modes ``modes (K,)`` for every sample: ``(K, T_f, B, 5)``, one decoder pass."""
        b = enc.shape[0]
        w_man = self.dec_lstm.weight_ih_l0[:, self.enc_dim :]
        lat = torch.remainder(modes, self.num_lat_classes)
        lon = torch.div(modes, self.num_lat_classes, rounding_mode="floor")
        col = w_man[:, lat] + w_man[:, self.num_lat_classes + lon]  # (4H, K)
        xw = (self._input_gates(enc).unsqueeze(0) + col.t().unsqueeze(1)).reshape(-1, 4 * self.decoder_size)
        out = self._output(self._decode_gates(xw), hist, modes.shape[0])
        return out.view(self.fut_len, modes.shape[0], b, 5).permute(1, 0, 2, 3)

    # ------------------------------------------------------------------------------------ entry points
    def teacher_forced(
        self,
        hist: Tensor,
        nbrs: Tensor,
        nbr_batch: Tensor,
        nbr_cell: Tensor,
        lat_enc: Tensor,
        lon_enc: Tensor,
    ) -> Tuple[Tensor, Tensor, Tensor]:
        """Training: the future of the true maneuver ``(T_f, B, 5)`` and the maneuver logits."""
        enc, lat_logit, lon_logit = self.encode(hist, nbrs, nbr_batch, nbr_cell)
        return self.decode(enc, lat_enc, lon_enc, hist), lat_logit, lon_logit

    @torch.jit.export
    def predict_modes(
        self, hist: Tensor, nbrs: Tensor, nbr_batch: Tensor, nbr_cell: Tensor
    ) -> Tuple[Tensor, Tensor, Tensor]:
        """All six maneuver modes ``(6, T_f, B, 5)`` (mode = lon * 3 + lat) and probabilities ``(B, 3)``, ``(B, 2)``."""
        enc, lat_logit, lon_logit = self.encode(hist, nbrs, nbr_batch, nbr_cell)
        modes = torch.arange(self.num_modes, device=hist.device)
        return self.decode_modes(enc, modes, hist), torch.softmax(lat_logit, 1), torch.softmax(lon_logit, 1)

    def forward(
        self, hist: Tensor, nbrs: Tensor, nbr_batch: Tensor, nbr_cell: Tensor
    ) -> Tuple[Tensor, Tensor, Tensor]:
        """Inference as the MPC uses it: the most likely maneuver's future ``(T_f, B, 5)`` (only that mode is
        decoded) and the maneuver probabilities ``(B, 3)``, ``(B, 2)``."""
        enc, lat_logit, lon_logit = self.encode(hist, nbrs, nbr_batch, nbr_cell)
        lat = torch.argmax(lat_logit, 1)
        lon = torch.argmax(lon_logit, 1)
        lat_enc = F.one_hot(lat, self.num_lat_classes).to(enc.dtype)
        lon_enc = F.one_hot(lon, self.num_lon_classes).to(enc.dtype)
        return (
            self.decode(enc, lat_enc, lon_enc, hist),
            torch.softmax(lat_logit, 1),
            torch.softmax(lon_logit, 1),
        )


# ---------------------------------------------------------------------------------------- losses
LOG_2PI = math.log(2.0 * math.pi)


def bivariate_nll(pred: Tensor, fut: Tensor) -> Tensor:
    """Negative log-likelihood of ``fut (..., 2)`` under the bivariate Gaussians ``pred (..., 5)`` (elementwise)."""
    mux, muy, sx, sy, rho = pred.unbind(-1)
    dx = (fut[..., 0] - mux) / sx
    dy = (fut[..., 1] - muy) / sy
    one_m_rho2 = 1.0 - rho * rho
    z = dx * dx + dy * dy - 2.0 * rho * dx * dy
    return 0.5 * z / one_m_rho2 + torch.log(sx) + torch.log(sy) + 0.5 * torch.log(one_m_rho2) + LOG_2PI


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def masked_mse(pred: Tensor, fut: Tensor, mask: Tensor) -> Tensor:
    """Mean squared Euclidean error of the means over the valid future steps (``mask (T_f, B)``)."""
    return masked_mean(((pred[..., 0:2] - fut) ** 2).sum(-1), mask)


def masked_nll(pred: Tensor, fut: Tensor, mask: Tensor, beta: float = 0.0) -> Tensor:
    """Mean bivariate NLL over the valid future steps. ``beta > 0``: beta-NLL (Seitzer et al., ICLR 2022),
    each step's NLL weighted by ``(sigma_x sigma_y)^beta`` (no gradient through the weight), so that
    uncertain, large-error samples are not down-weighted in the means' gradient (``beta = 1`` with
    ``sigma_x = sigma_y`` and ``rho = 0``: the means learn as under MSE; ``beta = 0``: the plain NLL of the
    reference)."""
    nll = bivariate_nll(pred, fut)
    if beta > 0.0:
        nll = nll * (pred[..., 2] * pred[..., 3]).detach().pow(beta)
    return masked_mean(nll, mask)


def mixture_nll(modes: Tensor, lat_prob: Tensor, lon_prob: Tensor, fut: Tensor) -> Tensor:
    """NLL ``(T_f, B)`` of the six-mode mixture (weights lat x lon probabilities), as the reference evaluates."""
    w = (lon_prob.unsqueeze(2) * lat_prob.unsqueeze(1)).reshape(lat_prob.shape[0], -1)  # mode = lon * 3 + lat
    ll = -bivariate_nll(modes, fut.unsqueeze(0)) + torch.log(w.clamp_min(1e-30)).t().unsqueeze(1)
    return -torch.logsumexp(ll, dim=0)
