"""What the converters (``datagen/convert.py``) share with the SUMO recorder: its per-flow table builder
(labels, anchors and social grids, so highD rows are built exactly as recorded rows are), its anchor-row
settings, its raw-recording record and its check of the output folder. The one module of the converters
that names the recorder's own modules."""

from datagen.build import SampleSpec, flow_tables
from datagen.pipeline import ConfigError, _check_out_dir, class_counts
from datagen.recorder import FlowRecording

check_out_dir = _check_out_dir
"""Refuse an ``out_dir`` that is a file, is not writable, or is a non-empty folder without a dataset."""

__all__ = ["ConfigError", "FlowRecording", "SampleSpec", "check_out_dir", "class_counts", "flow_tables"]
