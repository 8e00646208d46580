"""Shared fixtures: configs composed from conf/ exactly as the scripts compose them."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

os.environ.setdefault("PYTHONHASHSEED", "0")


def compose_config(name: str, overrides: list[str] | None = None):
    """The config ``python <script>.py overrides...`` would see."""
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(config_name=name, overrides=list(overrides or []))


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
