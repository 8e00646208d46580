"""``dataset_out``: what the closed loop's perception saw, written as a dataset in the recorder's format
(docs/training.md, Training data from the closed loop).

Each episode's job saves its :class:`controller.loop.recording.PerceivedTracks` under
``out_dir/perceived/<episode>_<policy>.npz`` (:func:`perceived_path`; the episode's name, with its
scenario); at the end of the run
:func:`write_loop_dataset` turns every saved episode into one dataset (dsId = the episode's place in name
order) through datagen's own table builder (:func:`datagen.tables.flow_tables`), time split
(:func:`datagen.tables.split_tables`), description (:func:`datagen.job.describe_dataset`) and writer
(:func:`datagen.writer.write_dataset`): ``TrainSet/ValSet/TestSet`` + ``meta.json`` that
``cslstm/train.py data.root=[data/sumo,DIR]`` trains on beside the recording. Anchor rows are kept for
the vehicles within the perception range of the ego (the ones the predictor can be asked about); their
tracks and neighbours are everything the perception tracked.
"""

from __future__ import annotations

import logging
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from controller.experiment.config import episode_name, evaluation_road
from controller.loop.recording import PERCEIVED_DIR, PerceivedTracks, within_range
from controller.loop.scenarios import NO_SCENARIO
from datagen.job import describe_dataset
from datagen.scenario import sumo_version
from datagen.tables import FlowTables, flow_tables, split_tables
from datagen.writer import write_dataset

log = logging.getLogger(__name__)

def perceived_path(out_dir: str | Path, flow: str, seed: int, policy: str, scenario: str = NO_SCENARIO) -> Path:
    """``out_dir/perceived/<episode>_<policy>.npz``: the episode named as its record
    (:func:`controller.experiment.config.episode_name`, with its scenario)."""
    return Path(out_dir) / PERCEIVED_DIR / f"{episode_name(flow, seed, scenario)}_{policy}.npz"


def episode_tables(
    tracks: PerceivedTracks, ds_id: int, name: str, cfg: DictConfig
) -> tuple[FlowTables, dict]:
    """One episode's tables (datagen's builder) with only the rows of vehicles within perception range."""
    road = evaluation_road(cfg)
    d = cfg.dataset
    samples = instantiate(d.samples, split=tuple(d.samples.split))
    rec, ego = tracks.recording(name)
    ft = flow_tables(rec, ds_id, road, instantiate(d.grid), instantiate(d.labels), samples)
    ft.traj = ft.traj[within_range(ft.traj, ego, float(cfg.perception.perception_range))]
    return ft, {"vehicles": int(ft.n_vehicles), "rows": int(len(ft.traj))}


def write_loop_dataset(cfg: DictConfig) -> dict | None:
    """Every saved episode of ``cfg.out_dir`` as one dataset in ``cfg.dataset_out`` (replacing a dataset
    there); returns its meta.json content (None: no episode was saved)."""
    files = sorted((Path(cfg.out_dir) / PERCEIVED_DIR).glob("*.npz"))
    if not files:
        log.warning("dataset_out: no episode saved its perceived tracks, no dataset written")
        return None
    d = cfg.dataset
    tables, datasets = [], []
    for i, f in enumerate(files, start=1):
        ft, stats = episode_tables(PerceivedTracks.load(f), i, f.stem, cfg)
        tables.append(ft)
        datasets.append({"dsId": i, "episode": f.stem, **stats})
    samples = instantiate(d.samples, split=tuple(d.samples.split))
    splits = split_tables(tables, samples)
    road = evaluation_road(cfg)
    rate = 1.0 / float(cfg.sumo.step_length)
    meta = {
        "source": "closed loop: controller/evaluate.py dataset_out (README, Training data from the closed loop)",
        "sumo_version": sumo_version(),
        **describe_dataset(
            road, instantiate(d.grid), instantiate(d.labels), samples, rate, tables, splits
        ),
        "perturbations": OmegaConf.to_container(cfg.perturbations, resolve=True),
        "perception": OmegaConf.to_container(cfg.perception, resolve=True),
        "checkpoint": str(cfg.checkpoint),
        "out_dir": str(Path(str(cfg.out_dir)).resolve()),  # the run it comes from (check_dataset_out)
        "datasets": datasets,
        "episodes": {"flows": list(cfg.flows), "seeds": list(cfg.seeds), "policies": list(cfg.policies)},
    }
    meta = write_dataset(Path(str(cfg.dataset_out)), str(d.format), splits, meta)
    c = meta["counts"]
    print(
        f"dataset_out: {len(files)} episode(s) -> {cfg.dataset_out}/ "
        + ", ".join(f"{s} {c[s]['rows']} rows" for s in ("train", "val", "test"))
        + f" (digest {meta['digest'][:16]})"
    )
    return meta

