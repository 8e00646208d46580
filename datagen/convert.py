"""python datagen/convert.py source=ngsim|highd raw_dir=DIR [out_dir=data/<source>] [format=mat|npz]

Convert raw NGSIM (US-101, I-80) or highD files into the dataset layout of the recorder (see
datagen/conversion.py, datagen/ngsim.py, datagen/highd.py).
"""

import sys

import hydra
from omegaconf import DictConfig

from datagen.conversion import ConvertError, convert
from datagen.dataset import DatasetError
from datagen.highd import HighdError
from datagen.ngsim import NgsimError


@hydra.main(config_path="../conf", config_name="convert", version_base=None)
def main(cfg: DictConfig) -> None:
    try:
        convert(cfg)
    except (ConvertError, NgsimError, HighdError, DatasetError, OSError) as exc:
        sys.exit(f"error: {exc}")


if __name__ == "__main__":
    main()
