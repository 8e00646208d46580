"""The evaluation's Hydra callback: checks the whole config and takes the ``out_dir`` before the multirun,
reports after it.

Before any job starts, :meth:`ReportCallback.on_multirun_start` runs every check that can fail before
SUMO does (:func:`controller.experiment.config.validate`), takes the ``out_dir``'s lock and starts or
resumes its run (:func:`controller.experiment.run.start_run`; a one-line error and exit status 1 for
any of these), and makes the local workers end with this process
(:func:`controller.experiment.workers.bind_local_workers`). At the end,
:meth:`ReportCallback.on_multirun_end` aggregates the run's episodes into ``results.json``, prints the
comparison table, draws the plots and frees the folder; it exits with status 1 when a policy finished
no episode at all. With ``dataset_out`` it also writes the perceived tracks as a dataset
(:mod:`controller.experiment.dataset`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from hydra.experimental.callback import Callback
from hydra.utils import instantiate
from omegaconf import DictConfig, open_dict, read_write

from controller.experiment.config import (
    EvaluationError,
    episode_name,
    launcher_jobs,
    paired_params,
    scenario_names,
    validate,
)
from controller.experiment.dataset import write_loop_dataset
from controller.experiment.replay import check_replay, plot_road
from controller.experiment.report import aggregate
from controller.experiment.run import RunError, finish_run, kept_note, start_run
from controller.experiment.workers import bind_local_workers, stop_local_workers

_ACTIVE: list[ReportCallback] = []
"""The callback of the run this process leads (for :func:`interrupted`)."""


def interrupted() -> str:
    """The one line for a Ctrl-C of the leader: ``interrupted; <what was kept>``. Frees the run's folder."""
    if not _ACTIVE or _ACTIVE[-1].run is None:
        return "interrupted; nothing was started, nothing written"
    stop_local_workers()
    cb = _ACTIVE.pop()
    finish_run(cb.out_dir, cb.run, cb.lock)
    return f"interrupted; {kept_note(cb.out_dir, cb.run)}"


class ReportCallback(Callback):
    """Checks and the run's start before the multirun; aggregates, prints and plots when it ends."""

    def __init__(self) -> None:
        self.run = None
        self.lock = None
        self.out_dir = None

    def __getstate__(self) -> dict:  # Hydra sends its callbacks to the workers: the lock stays here
        return {}

    def __setstate__(self, state: dict) -> None:
        self.__init__()

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        try:
            check_replay(config)  # a replay's recording first: its take-overs are the run's flows
            validate(config)
            episodes = [
                episode_name(str(f), int(s), sc)
                for sc in scenario_names(config)
                for f in config.flows
                for s in config.seeds
            ]
            n_jobs, capped = launcher_jobs(config, len(episodes))
            self.run, self.lock, notes = start_run(config, episodes)
        except (EvaluationError, RunError) as exc:
            sys.exit(f"error: {exc}")
        self.out_dir = Path(str(config.out_dir))
        _ACTIVE.append(self)
        if capped is not None:  # the launcher is built from this config after this callback
            with read_write(config), open_dict(config):
                config.hydra.launcher.n_jobs = n_jobs
            notes.append(capped)
        for line in notes:
            print(line, flush=True)
        bind_local_workers()

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        out_dir = Path(config.out_dir)
        try:
            results = self._report(config, out_dir)
        except OSError as exc:  # the disk full: results.json and traces.csv stay as they were (atomic)
            sys.exit(f"error: writing the report into '{out_dir}' failed ({exc.strerror or exc})")
        finally:
            if self.run is not None:
                finish_run(out_dir, self.run, self.lock)
            if self in _ACTIVE:
                _ACTIVE.remove(self)
        none = [p for p, s in results["summary"].items() if s is None]
        if none:
            what = (
                "every episode failed"
                if len(none) == len(results["summary"])
                else f"{', '.join(none)} finished no episode"
            )
            reasons = [f for f in results["failed"] if f["policy"] in none]
            if not reasons:
                sys.exit(f"error: {what}: none was recorded (see the messages above)")
            first = reasons[0]
            sys.exit(
                f"error: {what} ({len(reasons)} failure(s), listed in {out_dir / 'results.json'}): "
                f"{first['flow']} seed {first['seed']}: {str(first['reason']).splitlines()[0]}"
            )

    def _report(self, config: DictConfig, out_dir: Path) -> dict:
        results = aggregate(
            out_dir,
            list(config.policies),
            plots=True,
            quiet=False,
            figures_dir=config.get("figures_dir"),
            road=plot_road(config),
            ego_size=(float(config.ego.length), float(config.ego.width)),
            run=self.run,
            animation=instantiate(config.animation),
            paired=paired_params(config),
        )
        if config.get("dataset_out"):
            write_loop_dataset(config)
        return results
