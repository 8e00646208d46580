"""python cslstm/train.py [data=sumo|ngsim] [data.root=DIR] [trainer.max_epochs=N] [ckpt_path=last] [export_path=...]

Train CS-LSTM (Deo & Trivedi 2018) with Lightning, keep ``checkpoints/best.ckpt`` and ``last.ckpt``,
then export the best model as TorchScript + sidecar (cslstm/export.py) with its test metrics.
"""

from __future__ import annotations

import logging
import os
import sys
import warnings
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from cslstm.export import CheckpointError
from datagen.dataset import DatasetError

log = logging.getLogger("cslstm.train")


def model_kwargs(cfg: DictConfig, norm: dict) -> dict:
    """CSLSTM constructor arguments from the model + data configs and the train split's normalisation."""
    from cslstm.data import windows_from_cfg

    win = windows_from_cfg(cfg.data)
    m = OmegaConf.to_container(cfg.model, resolve=True)
    residual = bool(m.get("residual_cv", True))
    return {
        **m,
        "cells": int(cfg.data.grid.cells),
        "lanes": int(cfg.data.grid.lanes),
        "hist_len": win.hist_len,
        "fut_len": win.fut_len,
        "d_s": win.d_s,
        "sigma_min": float(cfg.data.sigma_min),
        "input_scale": list(norm["input_scale"]),
        "velocity_scale": list(norm["velocity_scale"]),
        "output_scale": list(norm["output_scale_residual" if residual else "output_scale"]),
    }


def _check_resume(path: Path, module) -> None:
    """A checkpoint of another shape is refused with one line (before Lightning's long message)."""
    import torch

    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        state = ckpt["state_dict"]
    except Exception as exc:
        raise CheckpointError(f"corrupt checkpoint '{path}': {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None
    mine = module.state_dict()
    for k, v in mine.items():
        if k not in state:
            raise CheckpointError(f"checkpoint '{path}' lacks '{k}': not a CS-LSTM checkpoint of this config")
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(
                f"checkpoint '{path}' is of another shape: '{k}' is {tuple(state[k].shape)}, this config's is {tuple(v.shape)}"
            )


def resolve_ckpt_path(cfg: DictConfig) -> Path | None:
    if cfg.ckpt_path in (None, "", "null"):
        return None
    p = Path(cfg.ckpt_dir) / "last.ckpt" if str(cfg.ckpt_path) == "last" else Path(str(cfg.ckpt_path))
    if not p.exists():
        raise CheckpointError(f"no checkpoint '{p}' to resume from (ckpt_path={cfg.ckpt_path})")
    return p


def run(cfg: DictConfig, extra_callbacks: tuple = ()) -> dict | None:
    """Train, test and export; returns the sidecar (None on DDP ranks other than 0)."""
    import lightning.pytorch as L
    import torch
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    from cslstm import export as ex
    from cslstm import metrics
    from cslstm.data import CSLSTMDataModule
    from datagen.dataset import UNIT_TO_M
    from cslstm.module import CSLSTMModule

    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*does not have many workers.*")
    warnings.filterwarnings("ignore", message=r".*LeafSpec.*")
    # the validation metrics are reduced across ranks by the module itself (sums), before they are logged
    warnings.filterwarnings("ignore", message=r".*when logging on epoch level in distributed setting.*")
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    units = str(cfg.data.units)
    if units not in UNIT_TO_M:
        raise DatasetError(f"data.units '{units}' unknown: use one of {sorted(UNIT_TO_M)}")
    dm = CSLSTMDataModule(cfg.data, seed=int(cfg.seed))
    dm.prepare("train", "val")
    ckpt_path = resolve_ckpt_path(cfg)
    norm = dm.splits["train"].normalisation(seed=int(cfg.seed))
    kwargs = model_kwargs(cfg, norm)
    trainer_kw = OmegaConf.to_container(cfg.trainer, resolve=True)
    module = CSLSTMModule(
        model=kwargs,
        lr=float(cfg.lr),
        lr_final=float(cfg.lr_final),
        max_epochs=int(trainer_kw.get("max_epochs") or 1),
        pretrain_epochs=int(cfg.pretrain_epochs),
        horizons_s=tuple(cfg.horizons_s),
        frame_rate_hz=float(cfg.data.frame_rate_hz),
        length_to_m=UNIT_TO_M[units],
        beta_nll=float(cfg.beta_nll),
        mean_loss=str(cfg.mean_loss),
    )
    if ckpt_path is not None:
        _check_resume(ckpt_path, module)
    ckpt_dir = Path(str(cfg.ckpt_dir))
    ckpt_cb = ModelCheckpoint(
        dirpath=ckpt_dir,
        filename="best",
        monitor="val/score",
        mode="min",
        save_top_k=1,
        save_last=True,
        save_on_exception=False,
        enable_version_counter=False,
        auto_insert_metric_name=False,
    )
    trainer = L.Trainer(
        **trainer_kw,
        callbacks=[ckpt_cb, *extra_callbacks],
        logger=TensorBoardLogger(str(cfg.log_dir), name="cslstm"),
        use_distributed_sampler=False,
        default_root_dir=str(ckpt_dir),
    )
    trainer.fit(module, datamodule=dm, ckpt_path=str(ckpt_path) if ckpt_path else None)
    if not trainer.is_global_zero:
        return None
    best = Path(ckpt_cb.best_model_path or ckpt_cb.last_model_path)
    state = torch.load(best, map_location="cpu", weights_only=False)
    module.load_state_dict(state["state_dict"])
    net = module.net.eval().cpu()
    dm.prepare("test")
    test = metrics.evaluate_split(
        net, dm.splits["test"], horizons_s=tuple(cfg.horizons_s), frame_rate_hz=float(cfg.data.frame_rate_hz),
        t_h=int(cfg.data.t_h), t_f=int(cfg.data.t_f), d_s=int(cfg.data.d_s), length_to_m=UNIT_TO_M[units],
        batch_size=int(cfg.data.eval_batch_size),
    )
    print(metrics.table(test))
    meta = dm.meta or {}
    g = cfg.data.grid
    sidecar = {
        "model": {k: v for k, v in kwargs.items() if k not in ("input_scale", "output_scale", "velocity_scale")},
        "grid": {"cells": int(g.cells), "cell_length": float(g.cell_length), "lanes": int(g.lanes), "left_step": int(g.left_step)},
        "t_h": int(cfg.data.t_h),
        "t_f": int(cfg.data.t_f),
        "d_s": int(cfg.data.d_s),
        "frame_rate_hz": float(cfg.data.frame_rate_hz),
        "units": {"length": units},
        "lateral_axis": "localX grows towards the left lane (lane ids grow by grid.left_step towards the left)",
        "normalisation": {
            "input_scale": kwargs["input_scale"],
            "output_scale": kwargs["output_scale"],
            "velocity_scale": kwargs["velocity_scale"],
            "residual_cv": bool(kwargs.get("residual_cv", True)),
            "note": "applied inside the model: inputs and outputs are in the dataset's units, relative to the target's current position",
        },
        "io": {
            "forward": "(hist (T_h/d_s+1, B, 2), nbrs (T_h/d_s+1, N, 2), nbr_batch (N,) int64, nbr_cell (N,) int64) -> "
            "(fut (T_f/d_s, B, 5) [mu_x, mu_y, sigma_x, sigma_y, rho] of the most likely maneuver, lat_prob (B, 3), lon_prob (B, 2))",
            "predict_modes": "same inputs -> (modes (6, T_f/d_s, B, 5), lat_prob, lon_prob); mode = lon * 3 + lat",
            "positions": "[localX (lateral), localY (longitudinal)] relative to the target's current position; history frames t-t_h..t every d_s, future t+d_s..t+t_f",
        },
        "maneuvers": {"lat": ["keep", "left", "right"], "lon": ["normal", "braking"]},
        "dataset": {"root": str(cfg.data.root), "digest": meta.get("digest"), "format": meta.get("format", cfg.data.get("format"))},
        "training": {
            "best_checkpoint": best.name,
            "best_epoch": int(state.get("epoch", -1)),
            "epochs": int(trainer.current_epoch),
            "global_step": int(trainer.global_step),
            "pretrain_epochs": int(cfg.pretrain_epochs),
            "mean_loss": str(cfg.mean_loss),
            "beta_nll": float(cfg.beta_nll),
            "lr": float(cfg.lr),
            "lr_final": float(cfg.lr_final),
            "batch_size": int(cfg.data.batch_size),
            "seed": int(cfg.seed),
            "train_samples": len(dm.splits["train"]),
            "val_samples": len(dm.splits["val"]),
        },
        "test_metrics": test,
        "torch_version": torch.__version__,
    }
    if cfg.export:
        path = ex.export(net, str(cfg.export_path), sidecar)
        print(f"exported {path} and {ex.sidecar_path(path)} (best epoch {sidecar['training']['best_epoch']})")
    return sidecar


@hydra.main(config_path="../conf", config_name="train", version_base=None)
def main(cfg: DictConfig) -> None:
    from cslstm.module import NonFiniteLossError

    try:
        run(cfg)
    except (DatasetError, CheckpointError, NonFiniteLossError) as exc:
        sys.exit(f"error: {exc}")
    except ValueError as exc:  # bad config values
        sys.exit(f"error: {str(exc).splitlines()[0]}")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")
    main()
