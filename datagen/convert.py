"""python datagen/convert.py source=ngsim|highd raw_dir=DIR [out_dir=data/<source>] [format=mat|npz]

Convert raw NGSIM (US-101, I-80) or highD files into the dataset layout of the recorder (see
datagen/conversion.py, datagen/ngsim.py, datagen/highd.py).
"""

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from datagen.conversion import ConvertError, convert
from datagen.dataset import DatasetError
from datagen.highd import HighdError
from datagen.ngsim import NgsimError
from datagen.writer import dataset_digest, interrupted_state


@hydra.main(config_path="../conf", config_name="convert", version_base=None)
def main(cfg: DictConfig) -> None:
    before = dataset_digest(Path(str(cfg.out_dir)))
    try:
        convert(cfg)
    except KeyboardInterrupt:  # Ctrl-C: the folder is replaced whole or not at all (datagen/writer.py)
        sys.exit(f"interrupted; {interrupted_state(Path(str(cfg.out_dir)), before)}")
    except (ConvertError, NgsimError, HighdError, DatasetError, OSError) as exc:
        sys.exit(f"error: {exc}")


if __name__ == "__main__":
    main()
