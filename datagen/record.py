"""python datagen/record.py [duration=1000] [flows=[light,dense]] [seed=42] [out_dir=data/sumo]
                         [format=npz|mat] [workers=2] [gui=true]

Simulate the highway flows in SUMO and record them as NGSIM-style tensors (docs/data.md; the job is
:func:`datagen.job.record`, its config ``conf/record.yaml``). Bad input: one line on stderr, exit 1.
"""

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from datagen.dataset import DatasetError
from datagen.job import ConfigError, RecordError, record
from datagen.writer import dataset_digest, interrupted_state


@hydra.main(config_path="../conf", config_name="record", version_base=None)
def main(cfg: DictConfig) -> None:
    before = dataset_digest(Path(str(cfg.out_dir)))
    try:
        record(cfg)
    except KeyboardInterrupt:  # Ctrl-C: the folder is replaced whole or not at all (datagen/writer.py)
        sys.exit(f"interrupted; {interrupted_state(Path(str(cfg.out_dir)), before)}")
    except (ConfigError, RecordError, DatasetError, RuntimeError, FileNotFoundError) as exc:
        sys.exit(f"error: {exc}")


if __name__ == "__main__":
    main()
