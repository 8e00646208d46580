"""SUMO highway traffic recorded as NGSIM-style tensors: the pipeline's first stage (docs/data.md).

``record.py`` is the Hydra entry; :mod:`datagen.job` checks the config and runs the flows in parallel;
:mod:`datagen.scenario` builds what SUMO runs (network, routes, command line, start) and
:mod:`datagen.perturbations` the random slow-downs; :mod:`datagen.simulate` steps one flow into a
``FlowRecording``; :mod:`datagen.tables` turns it into tracks, labels, grids and the split;
:mod:`datagen.writer` writes the dataset folder whole. Shared with the other stages: :mod:`datagen.road`
(lane geometry), :mod:`datagen.grid` (the social grid), :mod:`datagen.labels`, :mod:`datagen.dataset` (the
tables' layout and files) and :mod:`datagen.files` (atomic writes).
"""
