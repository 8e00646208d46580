"""The LightningModule that trains a :class:`cslstm.model.CSLSTM` (Deo & Trivedi's schedule).

The net is built outside and injected (``net``), as the optimizer is (``optimizer``, a partial); both come
from conf/ through ``hydra.utils.instantiate`` in cslstm/train.py.

- epochs ``< pretrain_epochs``: masked MSE of the teacher-forced (true maneuver) mean trajectory;
- after: masked bivariate-Gaussian NLL of the true maneuver's decoder output (``beta_nll > 0``: beta-NLL,
  see :func:`cslstm.model.masked_nll`) + lateral and longitudinal maneuver cross-entropy, each optionally
  class-weighted (``lat_class_weights`` / ``lon_class_weights``, :func:`class_weights`: lane changes are
  1-2 % of the samples);
- the optimizer (``optimizer``: a partial, Adam in conf/module/cslstm.yaml, called with the parameters),
  optionally cosine-decayed per epoch to ``lr_final``;
- validation (all six modes, :mod:`cslstm.metrics`): RMSE at 1..5 s of the most likely maneuver's mean,
  mixture NLL, maneuver accuracy, logged to TensorBoard (``val/...``).
  ``val/score`` (what the best checkpoint is chosen by) is the mean RMSE over the horizons, counted
  only once the NLL phase has started (during pre-training the maneuver heads are untrained).
- A non-finite loss or gradient raises :class:`NonFiniteLossError` before the optimizer step, so the
  weights and the last saved checkpoint stay the last good ones (checked on every DDP rank alike).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable

import lightning.pytorch as L
import torch
from torch.nn import functional as F

from cslstm import metrics
from cslstm.model import CSLSTM, masked_mse, masked_nll

BALANCED = "balanced"
"""``*_class_weights`` value: each class weighted by ``n / (k n_c)`` over the training split (scikit-learn's
``class_weight="balanced"``), so every class carries the same total weight in the cross-entropy."""

PRETRAIN_PENALTY = 1.0e6
"""Added to ``val/score`` (m) during pre-training, so the best checkpoint comes from the NLL phase."""


class NonFiniteLossError(RuntimeError):
    """Training produced a NaN/inf loss or gradient."""


def class_weights(spec, counts, head: str) -> torch.Tensor | None:
    """The cross-entropy class weights of one maneuver head (``head``: its name, for the error): ``spec``
    None (plain cross-entropy, the reference), :data:`BALANCED` (from ``counts``, the training split's
    samples per class) or one positive weight per class; ``counts`` has one entry per class."""
    k = len(counts)
    if spec is None:
        return None
    if isinstance(spec, str):
        if spec != BALANCED:
            raise ValueError(
                f"{head}_class_weights '{spec}' unknown: use null, {BALANCED} or a list of {k} weights"
            )
        n = torch.as_tensor(counts, dtype=torch.float64)
        if (n <= 0).any():
            raise ValueError(
                f"{head}_class_weights={BALANCED} needs every class in the training split, counts {list(counts)}: "
                f"give a list of {k} weights instead"
            )
        return (n.sum() / (k * n)).float()
    w = torch.as_tensor([float(v) for v in spec], dtype=torch.float32)
    if w.numel() != k or not bool(torch.isfinite(w).all()) or bool((w <= 0).any()):
        raise ValueError(
            f"{head}_class_weights {list(spec)}: give {k} finite weights > 0 (or null, {BALANCED})"
        )
    return w


def training_loss(
    net: CSLSTM,
    b: dict,
    pretraining: bool,
    mean_loss: str = "nll",
    beta_nll: float = 0.0,
    lat_weight: torch.Tensor | None = None,
    lon_weight: torch.Tensor | None = None,
) -> dict:
    """The training objective of one batch (teacher forcing of the true maneuver): ``{"loss": ..., parts}``.

    Pre-training: the masked MSE of the means. After: the fit of the Gaussians plus the lateral and
    longitudinal maneuver cross-entropy, the fit being the masked NLL (``mean_loss="nll"``, the reference;
    ``beta_nll > 0``: beta-NLL) or, with ``mean_loss="mse"``, the MSE of the means plus the NLL of
    (sigma, rho) around the means held fixed (so the rare large errors keep their weight in the means).
    ``lat_weight`` / ``lon_weight``: class weights of the two cross-entropies (:func:`class_weights`; the
    weighted mean over the batch, torch's ``cross_entropy(weight=...)``), None: unweighted."""
    lat_enc = F.one_hot(b["lat"], net.num_lat_classes).float()
    lon_enc = F.one_hot(b["lon"], net.num_lon_classes).float()
    pred, lat_logit, lon_logit = net.teacher_forced(
        b["hist"], b["nbrs"], b["nbr_batch"], b["nbr_cell"], lat_enc, lon_enc
    )
    fut, mask = b["fut"], b["fut_mask"]
    if pretraining:
        mse = masked_mse(pred, fut, mask)
        # the maneuver heads take no part yet; a zero term keeps them in the graph (DDP needs every
        # parameter to get a gradient, and this is cheaper than find_unused_parameters)
        unused = 0.0 * (lat_logit.sum() + lon_logit.sum())
        return {"loss": mse + unused, "mse": mse}
    nll = masked_nll(pred, fut, mask)
    parts = {"nll": nll}
    if mean_loss == "mse":
        held = torch.cat([pred[..., 0:2].detach(), pred[..., 2:]], dim=-1)
        parts["mse"] = masked_mse(pred, fut, mask)
        fit = parts["mse"] + masked_nll(held, fut, mask)
    elif beta_nll > 0:
        fit = masked_nll(pred, fut, mask, beta_nll)
    else:
        fit = nll
    lat_w = None if lat_weight is None else lat_weight.to(lat_logit)
    lon_w = None if lon_weight is None else lon_weight.to(lon_logit)
    parts["ce"] = F.cross_entropy(lat_logit, b["lat"], weight=lat_w) + F.cross_entropy(
        lon_logit, b["lon"], weight=lon_w
    )
    parts["loss"] = fit + parts["ce"]
    return parts


class CSLSTMModule(L.LightningModule):
    """``net``: the CS-LSTM to train; ``optimizer``: called with the parameters, returns the optimizer;
    ``lr_final``: the learning rate the cosine schedule reaches after ``max_epochs`` (None, or not below the
    optimizer's lr: constant); ``pretrain_epochs``: epochs of MSE before the NLL phase; ``mean_loss`` /
    ``beta_nll``: see :func:`training_loss`; ``horizons_s``, ``frame_rate_hz``: the validation RMSE's
    horizons; ``length_to_m``: metres per dataset length unit (metrics in m); ``lat_class_weights`` /
    ``lon_class_weights``: the maneuver cross-entropies' class weights (:func:`class_weights`), resolved
    with ``class_counts`` (``{"lat": [keep, left, right], "lon": [normal, braking]}``, the training
    split's; needed for :data:`BALANCED`)."""

    def __init__(
        self,
        net: CSLSTM,
        optimizer: Callable[[Iterable[torch.nn.Parameter]], torch.optim.Optimizer],
        lr_final: float | None = None,
        max_epochs: int | None = 1,
        pretrain_epochs: int = 5,
        horizons_s: tuple = metrics.HORIZONS_S,
        frame_rate_hz: float = 10.0,
        length_to_m: float = 1.0,
        beta_nll: float = 0.0,
        mean_loss: str = "nll",
        lat_class_weights: str | list | None = None,
        lon_class_weights: str | list | None = None,
        class_counts: dict | None = None,
    ) -> None:
        super().__init__()
        # the net's weights are in the state dict; the optimizer partial is no plain value a checkpoint
        # loads with torch.load(weights_only=True), as Lightning's resume does
        self.save_hyperparameters(ignore=["net", "optimizer"])
        self.net = net
        self.optimizer = optimizer
        self.lr_final = None if lr_final is None else float(lr_final)
        self.max_epochs = max(1, int(max_epochs or 1))
        self.pretrain_epochs = int(pretrain_epochs)
        self.steps = metrics.horizon_steps(horizons_s, frame_rate_hz, self.net.d_s, self.net.fut_len)
        self.length_to_m = float(length_to_m)
        self.beta_nll = float(beta_nll)
        if mean_loss not in ("nll", "mse"):
            raise ValueError(f"mean_loss '{mean_loss}' unknown: use nll (the reference) or mse")
        self.mean_loss = mean_loss
        counts = class_counts or {
            "lat": [1] * self.net.num_lat_classes,
            "lon": [1] * self.net.num_lon_classes,
        }
        if class_counts is None and BALANCED in (lat_class_weights, lon_class_weights):
            raise ValueError(f"class weights '{BALANCED}' need the training split's class_counts")
        self.lat_weight = class_weights(lat_class_weights, counts["lat"], "lat")
        self.lon_weight = class_weights(lon_class_weights, counts["lon"], "lon")
        self._val = None
        self._bad = None

    def in_pretraining(self) -> bool:
        return self.current_epoch < self.pretrain_epochs

    def training_step(self, batch, batch_idx):
        parts = training_loss(
            self.net,
            batch,
            self.in_pretraining(),
            self.mean_loss,
            self.beta_nll,
            self.lat_weight,
            self.lon_weight,
        )
        n = batch["hist"].shape[1]
        ddp = self.trainer.world_size > 1
        for name, value in parts.items():
            self.log(
                f"train/{name}",
                value,
                on_step=True,
                on_epoch=True,
                prog_bar=name == "loss",
                batch_size=n,
                sync_dist=ddp,
            )
        loss = parts["loss"]
        self._bad = None if torch.isfinite(loss) else f"loss {float(loss.detach())}"
        return loss

    def on_before_optimizer_step(self, optimizer) -> None:
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        bad = self._bad
        if bad is None and grads:
            norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads]))
            if not torch.isfinite(norm):
                bad = f"gradient norm {float(norm)}"
        flag = torch.tensor(0.0 if bad is None else 1.0, device=self.device)
        if self.trainer.world_size > 1:
            flag = self.trainer.strategy.reduce(flag, reduce_op="sum")
        if float(flag) > 0:
            raise NonFiniteLossError(
                f"non-finite training {bad or 'loss on another rank'} at epoch {self.current_epoch}, "
                f"step {self.global_step}: stopped before the update; the last good checkpoint is kept"
            )

    # ------------------------------------------------------------------------------------ validation
    def on_validation_epoch_start(self) -> None:
        self._val = None

    def validation_step(self, batch, batch_idx) -> None:
        self._val = metrics.accumulate(self._val, metrics.batch_sums(self.net, batch))

    def on_validation_epoch_end(self) -> None:
        total = self._val
        if total is None:
            return
        if self.trainer.world_size > 1:
            total = {k: self.trainer.strategy.reduce(v, reduce_op="sum") for k, v in total.items()}
        m = metrics.finish(total, self.steps, self.length_to_m)
        for h, r in zip(self.hparams.horizons_s, m["rmse_ml"], strict=True):
            self.log(f"val/rmse_{h}s", r, sync_dist=False)
        self.log("val/rmse_mean", m["rmse_mean"], prog_bar=True)
        self.log("val/nll", m["nll_mean"])
        self.log("val/lat_acc", m["lat_acc"])
        self.log("val/lon_acc", m["lon_acc"])
        penalty = (
            PRETRAIN_PENALTY
            if self.in_pretraining() and self.trainer.max_epochs > self.pretrain_epochs
            else 0.0
        )
        self.log("val/score", m["rmse_mean"] + penalty)
        self.val_metrics = m

    def on_train_epoch_start(self) -> None:
        self._t0 = time.perf_counter()

    def on_train_epoch_end(self) -> None:
        m = getattr(self, "val_metrics", None)
        loss = self.trainer.callback_metrics.get("train/loss_epoch")
        phase = "MSE" if self.in_pretraining() else "NLL+CE"
        msg = f"epoch {self.current_epoch}: {phase} loss {float(loss) if loss is not None else math.nan:.4f}"
        if m is not None:
            msg += (
                ", val RMSE 1..5 s "
                + " ".join(f"{r:.3f}" for r in m["rmse_ml"])
                + f" m, val NLL {m['nll_mean']:.3f}"
            )
        msg += f" ({time.perf_counter() - getattr(self, '_t0', time.perf_counter()):.0f} s)"
        if self.trainer.is_global_zero:
            print(msg, flush=True)

    def configure_optimizers(self):
        opt = self.optimizer(self.parameters())
        if self.lr_final is None or self.lr_final >= opt.defaults["lr"]:
            return opt
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=self.max_epochs, eta_min=self.lr_final)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
