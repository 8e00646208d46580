"""The paper's algorithms: numpy, CasADi and HiGHS only (no SUMO, Hydra, pandas or plotting).

- :mod:`~controller.mpc.vehicle`: dynamic bicycle model (Dynamic Bicycle Model, Table II), symbolic for the
  NMPC and numeric for the plant (:class:`~controller.mpc.vehicle.BicyclePlant`, ``step``);
- :mod:`~controller.mpc.decision`: per-lane point-mass MPC as an exact LP, lane cost and Algorithm 1
  (Lane-change Decision, Table I; :class:`~controller.mpc.decision.LaneChangeDecision`, ``decide``);
- :mod:`~controller.mpc.lp`: the LP back-ends (highspy, warm-started; casadi.conic);
- :mod:`~controller.mpc.control`: lane-change NMPC (Lane-change Control, Table III;
  :class:`~controller.mpc.control.LaneChangeController`, ``solve``);
- :mod:`~controller.mpc.codegen`: C code generation of the NLP and its compile cache.
"""
