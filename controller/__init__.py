"""Lane-change decision and control by MPC (Zheng, Wang, Lin), and the closed-loop experiment around it.

Three layers, each importing only the ones below it:

- :mod:`controller.mpc`: the paper's algorithms, pure maths (bicycle model, decision LP and
  Algorithm 1, NMPC);
- :mod:`controller.loop`: one closed-loop episode in SUMO (perception, predictors, the MPC driver);
- :mod:`controller.experiment`: the Hydra evaluation over flows, seeds and policies, its report and plots.

``controller/evaluate.py`` is the entry point.
"""
