"""Shared fixtures: configs composed from conf/ exactly as the scripts compose them."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

from controller.loop.hooks import EpisodeHook

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

os.environ.setdefault("PYTHONHASHSEED", "0")


def compose_config(name: str, overrides: list[str] | None = None):
    """The config ``python <script>.py overrides...`` would see."""
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(config_name=name, overrides=list(overrides or []))


@functools.cache
def _evaluate_config():
    return compose_config("evaluate")


def evaluate_params(key: str, **kwargs):
    """``cfg.<key>`` of the default evaluation (conf/evaluate.yaml) instantiated with ``kwargs``: e.g.
    ``"control"`` -> ControlParams, ``"decision"``, ``"vehicle"``, ``"road"``, ``"predictors.frozen_time"``
    (``_partial_=True``: the constructor with the config's arguments, to call with overrides)."""
    import controller.experiment.config  # noqa: F401 - registers the config's resolvers (not needed by every test)

    return instantiate(OmegaConf.select(_evaluate_config(), key, throw_on_missing=True), **kwargs)


@functools.cache
def paper_prediction():
    """conf/prediction/paper.yaml as the evaluation composes it (``prediction=paper``)."""
    return instantiate(compose_config("evaluate", ["prediction=paper"]).prediction)


class KeepSlowdowns(EpisodeHook):
    """An episode hook that appends the episode's random slow-downs (:class:`datagen.perturbations.SlowDowns`:
    every vehicle's generator and its time on the road) to ``into``."""

    def __init__(self, into: list) -> None:
        self.into = into

    def start(self, env, policy) -> None:
        self.into.append(env.slowdowns)


SHORT_RECORDING = [
    "flows=[dense,mixed]",
    "duration=40",
    "warmup_time=60",
    "workers=1",
    "progress=false",
]
"""Tens of seconds of real SUMO traffic: what the tests record."""


@pytest.fixture(scope="session")
def recorded_dataset(tmp_path_factory) -> Path:
    """A short real SUMO recording (npz), made once per test session."""
    from datagen.job import record

    out = tmp_path_factory.mktemp("rec") / "sumo"
    record(compose_config("record", SHORT_RECORDING + [f"out_dir={out}"]))
    return out


def _mount_tmpfs(path: Path, options: str) -> None:
    """A tmpfs at ``path`` (needs root, as these tests run in CI's container); skips the test otherwise."""
    import subprocess

    path.mkdir(parents=True, exist_ok=True)
    res = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True
    )
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.strip() or res.returncode})")


@pytest.fixture
def readonly_dir(tmp_path):
    """A folder on a read-only file system (a tmpfs mounted read-only): unwritable even for root, unlike a
    chmod'ed folder."""
    import subprocess

    d = tmp_path / "read-only"
    _mount_tmpfs(d, "ro,size=64k")
    yield d
    subprocess.run(["umount", str(d)], check=False)


@pytest.fixture
def full_disk(tmp_path):
    """A writable folder on a 64 KiB tmpfs: a real disk-full error for anything larger."""
    import subprocess

    d = tmp_path / "small-disk"
    _mount_tmpfs(d, "size=64k")
    yield d
    subprocess.run(["umount", str(d)], check=False)
