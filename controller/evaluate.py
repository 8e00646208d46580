"""python controller/evaluate.py [suite=full] [control=paper] [checkpoint=checkpoints/cslstm.pt] [flows=[...]]
                                 [seeds=[...]] [duration=120] [policies=[sumo,frozen_time,cslstm]] [out_dir=...]
                                 [gui=true] [hydra/launcher=ray]

The paper's closed-loop comparison in SUMO (see controller/experiment/ and conf/evaluate.yaml).
"""

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from controller.experiment.callback import interrupted
from controller.experiment.config import EvaluationError, check_group_overrides
from controller.experiment.job import run_job

CONF = Path(__file__).resolve().parents[1] / "conf"


@hydra.main(config_path="../conf", config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> dict:
    return run_job(cfg)


if __name__ == "__main__":
    try:
        check_group_overrides(sys.argv[1:], CONF)
    except EvaluationError as exc:
        sys.exit(f"error: {exc}")
    try:
        main()
    except KeyboardInterrupt:  # Ctrl-C: one line saying what the run kept
        sys.exit(interrupted())
