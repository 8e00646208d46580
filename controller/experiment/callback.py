"""The evaluation's Hydra callback: checks the whole config before the multirun, reports after it.

Before any job starts, :meth:`ReportCallback.on_multirun_start` runs every check that can fail before
SUMO does (:func:`controller.experiment.config.validate`; a one-line error and exit status 1) and clears
earlier episodes of the ``out_dir``; at the end, :meth:`ReportCallback.on_multirun_end` aggregates every
finished episode into ``results.json``, prints the comparison table and draws the plots, and with
``dataset_out`` writes the perceived tracks as a dataset (:mod:`controller.experiment.dataset`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from controller.experiment.config import EvaluationError, evaluation_road, validate
from controller.experiment.dataset import PERCEIVED_DIR, write_loop_dataset
from controller.experiment.report import aggregate


class ReportCallback(Callback):
    """Checks before the multirun starts; aggregates, prints and plots when it ends."""

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        try:
            validate(config)
        except EvaluationError as exc:
            sys.exit(f"error: {exc}")
        out = Path(config.out_dir)
        for sub in ("episodes", "traces", PERCEIVED_DIR):  # a fresh comparison: earlier episodes go
            d = out / sub
            if d.exists():
                for p in d.iterdir():
                    p.unlink()

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        aggregate(
            Path(config.out_dir),
            list(config.policies),
            plots=True,
            quiet=False,
            figures_dir=config.get("figures_dir"),
            road=evaluation_road(config),
            ego_size=(float(config.ego.length), float(config.ego.width)),
        )
        if config.get("dataset_out"):
            write_loop_dataset(config)
