"""python cslstm/train.py [data=sumo|ngsim] [data.root=DIR] [trainer.max_epochs=N] [ckpt_path=last]
[export_path=...] [module.mean_loss=nll ...]

Train CS-LSTM (Deo & Trivedi 2018) with Lightning, keep ``checkpoints/best.ckpt`` and ``last.ckpt``,
then export the best model as TorchScript + sidecar (cslstm/export.py) with its test metrics.

Everything is instantiated from conf/train.yaml: the data module (conf/data), the net (conf/model, with
the sizes the data fixes), the LightningModule with the net injected (conf/module, its optimizer a
partial), the checkpoint callback, the logger and the trainer (conf/trainer).
"""

from __future__ import annotations

import logging
import os
import sys
import warnings
from pathlib import Path

import hydra
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig

from cslstm import export, metrics
from cslstm.export import CheckpointError
from datagen.dataset import DatasetError


def quiet_lightning() -> None:
    """Keep Lightning's rank-zero banners and the warnings that do not apply here out of the output."""
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*does not have many workers.*")
    warnings.filterwarnings("ignore", message=r".*LeafSpec.*")
    # the validation metrics are reduced across ranks by the module itself (sums), before they are logged
    warnings.filterwarnings("ignore", message=r".*when logging on epoch level in distributed setting.*")


def resolve_ckpt_path(cfg: DictConfig) -> Path | None:
    """The checkpoint to resume from (``ckpt_path``: null, ``last`` or a path), which must exist."""
    if cfg.ckpt_path in (None, "", "null"):
        return None
    p = Path(cfg.ckpt_dir) / "last.ckpt" if str(cfg.ckpt_path) == "last" else Path(str(cfg.ckpt_path))
    if not p.exists():
        raise CheckpointError(f"no checkpoint '{p}' to resume from (ckpt_path={cfg.ckpt_path})")
    return p


def check_resume(path: Path, module) -> None:
    """A checkpoint of another shape is refused with one line (before Lightning's long message)."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        state = ckpt["state_dict"]
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise CheckpointError(f"corrupt checkpoint '{path}': {type(exc).__name__}: {first}") from None
    for k, v in module.state_dict().items():
        if k not in state:
            raise CheckpointError(f"checkpoint '{path}' lacks '{k}': not a CS-LSTM checkpoint of this config")
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(
                f"checkpoint '{path}' is of another shape: '{k}' is {tuple(state[k].shape)}, "
                f"this config's is {tuple(v.shape)}"
            )


def load_best(module, trainer) -> dict:
    """Load the best checkpoint's weights into ``module``; what the run produced, for the sidecar."""
    cb = trainer.checkpoint_callback
    best = Path(cb.best_model_path or cb.last_model_path)
    state = torch.load(best, map_location="cpu", weights_only=False)
    module.load_state_dict(state["state_dict"])
    return {
        "best_checkpoint": best.name,
        "best_epoch": int(state.get("epoch", -1)),
        "epochs": int(trainer.current_epoch),
        "global_step": int(trainer.global_step),
    }


def evaluate_test(cfg: DictConfig, dm, net) -> dict:
    """The test split's table (:func:`cslstm.metrics.evaluate_split`) of ``net``."""
    dm.prepare("test")
    d = cfg.data
    return metrics.evaluate_split(
        net,
        dm.splits["test"],
        horizons_s=tuple(cfg.horizons_s),
        frame_rate_hz=float(d.frame_rate_hz),
        t_h=int(d.t_h),
        t_f=int(d.t_f),
        d_s=int(d.d_s),
        length_to_m=dm.length_to_m,
        batch_size=int(d.eval_batch_size),
    )


def run(cfg: DictConfig, extra_callbacks: tuple = ()) -> dict | None:
    """Train, test and export; returns the sidecar (None on DDP ranks other than 0)."""
    import lightning.pytorch as L  # here, not at the top: a few seconds of start-up

    from cslstm.data import CSLSTMDataModule

    quiet_lightning()
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    dm = CSLSTMDataModule(cfg.data, seed=int(cfg.seed))
    dm.prepare("train", "val")
    ckpt_path = resolve_ckpt_path(cfg)
    inputs = dm.model_inputs(residual_cv=bool(cfg.model.get("residual_cv", True)))
    net = instantiate(cfg.model, **inputs, _convert_="all")
    module = instantiate(cfg.module, net=net, length_to_m=dm.length_to_m)
    if ckpt_path is not None:
        check_resume(ckpt_path, module)
    trainer = instantiate(
        cfg.trainer,
        callbacks=[instantiate(cfg.model_checkpoint), *extra_callbacks],
        logger=instantiate(cfg.logger),
        use_distributed_sampler=False,  # cslstm.data.BatchSampler shards the batches over the ranks itself
        default_root_dir=str(cfg.ckpt_dir),
    )
    trainer.fit(module, datamodule=dm, ckpt_path=str(ckpt_path) if ckpt_path else None)
    if not trainer.is_global_zero:
        return None
    outcome = load_best(module, trainer)
    outcome |= {"train_samples": len(dm.splits["train"]), "val_samples": len(dm.splits["val"])}
    net = module.net.eval().cpu()
    test = evaluate_test(cfg, dm, net)
    print(metrics.table(test))
    print(metrics.axis_table(test))
    sidecar = export.build_sidecar(cfg, inputs, dataset_meta=dm.meta, run=outcome, test_metrics=test)
    if cfg.export:
        path = export.export(net, str(cfg.export_path), sidecar)
        print(f"exported {path} and {export.sidecar_path(path)} (best epoch {outcome['best_epoch']})")
    return sidecar


@hydra.main(config_path="../conf", config_name="train", version_base=None)
def main(cfg: DictConfig) -> None:
    from cslstm.module import NonFiniteLossError  # imports lightning

    try:
        run(cfg)
    except (DatasetError, CheckpointError, NonFiniteLossError) as exc:
        sys.exit(f"error: {exc}")
    except ValueError as exc:  # bad config values
        sys.exit(f"error: {str(exc).splitlines()[0]}")
    except InstantiationException as exc:  # a constructor refused a config node's values (its own message)
        sys.exit(f"error: {str(exc.__cause__ or exc).splitlines()[0]}")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")
    main()
