"""python cslstm/train.py [data=sumo|ngsim] [data.root=DIR] [trainer.max_epochs=N] [ckpt_path=last]
[export_path=...] [module.mean_loss=nll ...]

Train CS-LSTM (Deo & Trivedi 2018) with Lightning, keep ``checkpoints/best.ckpt`` and ``last.ckpt``
(the last epoch's state, cslstm/checkpoint.py; a fresh run into a ``ckpt_dir`` holding them is refused
unless ``ckpt_path=last`` or ``ckpt_overwrite=true``), then export the best model as TorchScript with
its sidecar embedded (cslstm/export.py) and its test metrics. An existing ``export_path`` is replaced
only by a model better than frozen time on the validation split at every horizon
(``export_only_if_better``); another goes beside it (``<name>.candidate.pt``), and the run says so in
one line.

Lightning checkpoints are read as data (``torch.load(weights_only=True)``, Lightning's resume too): a
file that holds anything but tensors and plain values is refused, never executed. The output paths and
the epoch count are checked before any data is read.

Everything is instantiated from conf/train.yaml: the data module (conf/data), the net (conf/model, with
the sizes the data fixes), the LightningModule with the net injected (conf/module, its optimizer a
partial), the checkpoint callback, the logger and the trainer (conf/trainer).
"""

from __future__ import annotations

import logging
import os
import pickle
import re
import signal
import sys
import warnings
from pathlib import Path

import hydra
import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig

from cslstm import calibrate, export, metrics
from cslstm.checkpoint import (
    AtomicCheckpointIO,
    foreign_checkpoints_problem,
    remove_checkpoints,
    run_checkpoint_names,
)
from cslstm.export import CheckpointError
from datagen.dataset import DatasetError
from datagen.files import output_dir_problem, output_file_problem

CANDIDATE_SUFFIX = ".candidate"
"""Inserted before ``.pt``: where a model not better than frozen time goes beside an existing export."""


class TrainConfigError(ValueError):
    """A training setting refused before any data is read (one line)."""


class TrainingInterrupted(RuntimeError):
    """Ctrl-C during training; the message says what was kept."""


def checkpoint_names(cfg: DictConfig) -> list[str]:
    """The checkpoint files this run writes into ``ckpt_dir`` (best.ckpt, last.ckpt)."""
    return run_checkpoint_names([cfg.model_checkpoint, cfg.last_checkpoint])


def check_config(cfg: DictConfig) -> None:
    """What can be refused before training starts: the epoch count and the output paths."""
    epochs = cfg.trainer.get("max_epochs")
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise TrainConfigError(
            f"trainer.max_epochs must be a whole number >= 1, got {epochs}: e.g. trainer.max_epochs=16"
        )
    problems = [
        output_dir_problem(str(cfg.ckpt_dir), "ckpt_dir"),
        output_dir_problem(str(cfg.log_dir), "log_dir"),
    ]
    if cfg.export:
        problems.append(output_file_problem(str(cfg.export_path), "export_path"))
        if not str(cfg.export_path).endswith(".pt"):
            problems.append(
                f"export_path '{cfg.export_path}' must end in .pt (the sidecar copy goes beside it as .json)"
            )
    resume = cfg.ckpt_path not in (None, "", "null")
    problems.append(
        foreign_checkpoints_problem(
            str(cfg.ckpt_dir), checkpoint_names(cfg), resume, bool(cfg.ckpt_overwrite)
        )
    )
    for problem in problems:
        if problem is not None:
            raise TrainConfigError(problem)


def load_checkpoint(path: Path) -> dict:
    """A Lightning checkpoint read as data only (``weights_only=True``); one line on anything wrong."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
        what = f" ({found[1]})" if found else ""
        raise CheckpointError(
            f"checkpoint '{path}' holds more than tensors and plain values{what}: refused, loading it could "
            "run code; use a checkpoint cslstm/train.py wrote"
        ) from None
    except Exception as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise CheckpointError(f"corrupt checkpoint '{path}': {type(exc).__name__}: {first}") from None


def quiet_lightning() -> None:
    """Keep Lightning's rank-zero banners and the warnings that do not apply here out of the output."""
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*does not have many workers.*")
    warnings.filterwarnings("ignore", message=r".*LeafSpec.*")
    # ckpt_dir holding checkpoints is refused before training unless resuming or ckpt_overwrite=true
    warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")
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
    """A checkpoint that holds code, or of another shape, is refused with one line (before Lightning's
    long message)."""
    ckpt = load_checkpoint(path)
    state = ckpt.get("state_dict") if isinstance(ckpt, dict) else None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint '{path}' has no state_dict: not a Lightning checkpoint")
    for k, v in module.state_dict().items():
        if k not in state:
            raise CheckpointError(f"checkpoint '{path}' lacks '{k}': not a CS-LSTM checkpoint of this config")
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(
                f"checkpoint '{path}' is of another shape: '{k}' is {tuple(state[k].shape)}, "
                f"this config's is {tuple(v.shape)}"
            )


def load_best(module, trainer) -> dict:
    """Load the best checkpoint's weights into ``module`` (the last one where no score was logged); what
    the run produced, for the sidecar."""
    saved = [cb.best_model_path for cb in trainer.checkpoint_callbacks if cb.best_model_path]
    if not saved:
        raise CheckpointError(
            f"training saved no checkpoint in '{trainer.checkpoint_callback.dirpath}': nothing to export"
        )
    best = Path(saved[0])
    state = load_checkpoint(best)
    module.load_state_dict(state["state_dict"])
    return {
        "best_checkpoint": best.name,
        "best_epoch": int(state.get("epoch", -1)),
        "epochs": int(trainer.current_epoch),
        "global_step": int(trainer.global_step),
    }


def _sample_geometry(cfg: DictConfig, dm) -> dict:
    """What both scorings of a split read of the data: frame rate, history and future lengths, the
    model's step, the length unit and the batch size."""
    d = cfg.data
    return {
        "frame_rate_hz": float(d.frame_rate_hz),
        "t_h": int(d.t_h),
        "t_f": int(d.t_f),
        "d_s": int(d.d_s),
        "length_to_m": dm.length_to_m,
        "batch_size": int(d.eval_batch_size),
    }


def evaluate_on(cfg: DictConfig, dm, net, split: str) -> dict:
    """The table of ``net`` against frozen time on ``split`` (:func:`cslstm.metrics.evaluate_split`):
    the test split's for the sidecar, the validation split's for the export decision."""
    dm.prepare(split)
    return metrics.evaluate_split(
        net, dm.splits[split], horizons_s=tuple(cfg.horizons_s), **_sample_geometry(cfg, dm)
    )


def calibrate_on(cfg: DictConfig, dm, net, split: str) -> dict:
    """The per-step RMSE of ``net`` and of frozen time on ``split`` (:func:`cslstm.calibrate.calibration`),
    stored in the sidecar for the closed loop's margins (``prediction.margin=rmse``)."""
    dm.prepare(split)
    cal = calibrate.calibration(net, dm.splits[split], **_sample_geometry(cfg, dm))
    return {"split": split, "dataset_digest": (dm.meta or {}).get("digest"), **cal}


def candidate_path(path: Path) -> Path:
    return path.with_name(path.stem + CANDIDATE_SUFFIX + path.suffix)


def export_model(cfg: DictConfig, net, sidecar: dict, val: dict) -> tuple[Path, str]:
    """Export ``net``: over ``export_path`` if nothing is there, if ``export_only_if_better`` is false, or
    if the model beats frozen time on validation (``val``) at every horizon; else beside it
    (:func:`candidate_path`). Returns the path written and the line to print."""
    target = Path(str(cfg.export_path))
    model, ft = val["rmse_m"]["cslstm"], val["rmse_m"]["frozen_time"]
    better = all(m < f for m, f in zip(model, ft, strict=True))
    last = f"{val['horizons_s'][-1]} s: {model[-1]:.3f} m against {ft[-1]:.3f} m"
    if target.exists() and bool(cfg.export_only_if_better) and not better:
        side = candidate_path(target)
        export.export(net, side, sidecar)
        return side, (
            f"kept {target}: the new model is not better than frozen time on validation at every horizon "
            f"({last}); wrote it beside as {side} (copy it over {target}, or rerun with "
            "export_only_if_better=false, to use it)"
        )
    export.export(net, target, sidecar)
    return (
        target,
        f"exported {target} and {export.sidecar_path(target)} (validation RMSE at {last} for frozen time)",
    )


def fit(trainer, module, dm, ckpt_path: Path | None) -> None:
    """``trainer.fit``; Ctrl-C (Lightning's graceful stop, which exits the process) raises
    :class:`TrainingInterrupted` naming the checkpoints kept, and puts back the SIGINT handler that
    Lightning replaced."""
    handler = signal.getsignal(signal.SIGINT)
    try:
        trainer.fit(module, datamodule=dm, ckpt_path=str(ckpt_path) if ckpt_path else None, weights_only=True)
    except SystemExit:
        if not trainer.interrupted:
            raise
        signal.signal(signal.SIGINT, handler)
        raise TrainingInterrupted(kept_checkpoints(trainer)) from None


def kept_checkpoints(trainer) -> str:
    """What an interrupted run leaves: its last checkpoint (with its epoch) and how to resume."""
    last = [Path(cb.best_model_path) for cb in trainer.checkpoint_callbacks[1:] if cb.best_model_path]
    if not last or not last[0].is_file():
        return f"no checkpoint was saved yet in '{trainer.checkpoint_callback.dirpath}'; nothing to resume"
    epoch = load_checkpoint(last[0]).get("epoch", -1)
    return f"kept {last[0]} (epoch {epoch}) and the best so far beside it; resume with ckpt_path=last"


def run(cfg: DictConfig, extra_callbacks: tuple = ()) -> dict | None:
    """Train, test and export; returns the sidecar (None on DDP ranks other than 0)."""
    import lightning.pytorch as L  # here, not at the top: a few seconds of start-up

    from cslstm.data import CSLSTMDataModule

    check_config(cfg)
    quiet_lightning()
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)
    dm = CSLSTMDataModule(cfg.data, seed=int(cfg.seed))
    dm.prepare("train", "val")
    ckpt_path = resolve_ckpt_path(cfg)
    inputs = dm.model_inputs(residual_cv=bool(cfg.model.get("residual_cv", True)))
    net = instantiate(cfg.model, **inputs, _convert_="all")
    module = instantiate(cfg.module, net=net, length_to_m=dm.length_to_m, class_counts=dm.class_counts())
    if ckpt_path is not None:
        check_resume(ckpt_path, module)
    elif bool(cfg.ckpt_overwrite) and rank_zero_only.rank == 0:
        remove_checkpoints(cfg.ckpt_dir, checkpoint_names(cfg))
    trainer = instantiate(
        cfg.trainer,
        # the best first: it is trainer.checkpoint_callback, what load_best reads
        callbacks=[instantiate(cfg.model_checkpoint), instantiate(cfg.last_checkpoint), *extra_callbacks],
        logger=instantiate(cfg.logger),
        plugins=[AtomicCheckpointIO()],
        use_distributed_sampler=False,  # cslstm.data.BatchSampler shards the batches over the ranks itself
        default_root_dir=str(cfg.ckpt_dir),
    )
    fit(trainer, module, dm, ckpt_path)
    if not trainer.is_global_zero:
        return None
    outcome = load_best(module, trainer)
    outcome |= {"train_samples": len(dm.splits["train"]), "val_samples": len(dm.splits["val"])}
    net = module.net.eval().cpu()
    test = evaluate_on(cfg, dm, net, "test")
    print(metrics.table(test))
    print(metrics.axis_table(test))
    sidecar = export.build_sidecar(cfg, inputs, dataset_meta=dm.meta, run=outcome, test_metrics=test)
    if cfg.export:
        sidecar["calibration"] = calibrate_on(cfg, dm, net, "val")
        _, line = export_model(cfg, net, sidecar, evaluate_on(cfg, dm, net, "val"))
        print(f"{line}; best epoch {outcome['best_epoch']}")
    return sidecar


def after_interrupt(cfg: DictConfig) -> str:
    """What a Ctrl-C outside ``fit`` leaves: the checkpoints in ``ckpt_dir`` and the export (atomic
    writes: each file whole or as it was)."""
    found = [n for n in checkpoint_names(cfg) if (Path(str(cfg.ckpt_dir)) / n).is_file()]
    kept = f"checkpoints {', '.join(found)} kept in '{cfg.ckpt_dir}'" if found else "no checkpoint written"
    return f"{kept}; '{cfg.export_path}' is whole (as before, or the new export)"


@hydra.main(config_path="../conf", config_name="train", version_base=None)
def main(cfg: DictConfig) -> None:
    from cslstm.module import NonFiniteLossError  # imports lightning

    try:
        run(cfg)
    except TrainingInterrupted as exc:
        sys.exit(f"interrupted; {exc}")
    except KeyboardInterrupt:  # before or after fit: the data loading, the test table, the export
        sys.exit(f"interrupted; {after_interrupt(cfg)}")
    except (DatasetError, CheckpointError, NonFiniteLossError, TrainConfigError) as exc:
        sys.exit(f"error: {exc}")
    except OSError as exc:  # the disk full, a folder gone: what was written stays whole (atomic writes)
        sys.exit(f"error: {exc.strerror or exc}: '{exc.filename}'" if exc.filename else f"error: {exc}")
    except ValueError as exc:  # bad config values
        sys.exit(f"error: {str(exc).splitlines()[0]}")
    except InstantiationException as exc:  # a constructor refused a config node's values (its own message)
        sys.exit(f"error: {str(exc.__cause__ or exc).splitlines()[0]}")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")
    main()
