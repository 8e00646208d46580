"""Lane-change decision and control by MPC (Zheng, Wang, Lin), the paper's two modules.

- :mod:`controller.mpc.vehicle`: dynamic bicycle model (paper, Dynamic Bicycle Model, Table II) as a
  CasADi function for the optimiser and a fast numpy RK4 step for the closed-loop plant.
- :mod:`controller.mpc.decision`: per-lane point-mass MPC, an exact LP (paper, Lane-change Decision,
  Table I) and the lane selection of Algorithm 1.
- :mod:`controller.mpc.control`: lane-change NMPC on the bicycle model (paper, Lane-change Control,
  Table III, Constraints).
"""
