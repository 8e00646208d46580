"""python controller/evaluate.py [suite=full] [checkpoint=checkpoints/cslstm.pt] [flows=[...]] [seeds=[...]]
                                 [duration=120] [policies=[sumo,frozen_time,cslstm]] [out_dir=...] [gui=true]

The paper's closed-loop comparison in SUMO (see controller/experiment/ and conf/evaluate.yaml).
"""

import hydra
from omegaconf import DictConfig

from controller.experiment.job import run_job


@hydra.main(config_path="../conf", config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> dict:
    return run_job(cfg)


if __name__ == "__main__":
    main()
