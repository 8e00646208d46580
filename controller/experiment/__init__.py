"""The evaluation behind ``controller/evaluate.py``: every policy on the same (flow, seed) episodes.

- :mod:`~controller.experiment.config`: the config's checks and the objects built from it;
- :mod:`~controller.experiment.job`: one Hydra job, one (flow, seed) with every policy;
- :mod:`~controller.experiment.callback`: checks before the multirun, the report after it;
- :mod:`~controller.experiment.report`: ``results.json`` and the comparison table;
- :mod:`~controller.experiment.plots`: the paper's Figs. 4-7 and a top-down lane change.
"""
