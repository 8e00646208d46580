# control=paper: the lane-change NMPC on the dynamic bicycle model as the paper states it (Lane-change
# Control: Table III, Constraints), its leader-distance hinge max(0, d_safe - d_l) at the constant
# d_safe = 3b. The evaluation's default, control=time_gap (conf/control/time_gap.yaml), is this with the
# hinge at d0 + t_h u instead (docs/control.md says why).
# y_min / y_max come from the road (conf/road: y_min = -9.6 m, y_max = 0 m, paper Constraints).
_target_: controller.mpc.control.ControlParams
_convert_: all
T: ${decision.T}     # steps, project's choice: the decision's horizon (Table I)
T_s: ${decision.T_s} # s, the decision's time step
v_ref: ${decision.v_ref}   # m/s, Table I reference speed
lambda_v: 1.0        # Table III
lambda_y: 100.0      # Table III
lambda_delta: 1.0e5  # Table III
lambda_ddelta: 1.0e4 # Table III
lambda_a: 1.0        # Table III
lambda_da: 50.0      # Table III
lambda_l: 500.0      # Table III
d_safe: ${decision.d_safe}   # m, d_safe = 3b (leader distance penalty, Cost Function)
t_h: 0.0            # s, the hinge's time gap: desired gap d_safe + t_h u; the paper's is constant
v_min: 20.0          # m/s, Constraints (softened)
v_max: 30.0          # m/s, Constraints (softened)
delta_min_deg: -5.0  # deg, Constraints
delta_max_deg: 5.0   # deg, Constraints
a_min: ${decision.a_min}   # m/s^2, Constraints (as the decision's)
a_max: ${decision.a_max}   # m/s^2, Constraints (as the decision's)
w_v_soft: 100.0      # project's choice: linear weight of the speed-bound slack per m/s; below lambda_l so a slow leader's gap beats v_min
solver: fatrop       # project's choice: fatrop (structure-exploiting IP) or ipopt
max_iter: 50         # project's choice
tol: 1.0e-6          # project's choice
codegen: true        # project's choice: compile the NLP to C once (cached), uncompiled when no compiler
codegen_flags: ["-O1"]          # project's choice
cache_dir: ~/.cache/lanechange-mpc  # project's choice
compiler: gcc                   # project's choice
fallback_k_y: 0.05   # rad/m, project's choice: keep-lane fallback law delta = k_y (y_c - y) - k_phi phi
fallback_k_phi: 1.0  # project's choice
fallback_brake: 2.0  # m/s^2, project's choice: fallback a = max(a_min, -fallback_brake)
solver_options: {}   # project's choice: extra solver plugin options
retry_solver: ipopt  # project's choice: cold second try when the first solver fails (null: none)
retry_max_iter: 300  # project's choice: the cold retry's cap; a cold start from the straight-ahead guess
                     # with the leader inside the desired gap needs ~100-250 iterations (50 failed, then braked)
# How the NLP is solved each step (docs/control.md, How the NMPC is solved). converged: to convergence by
# `solver` from the shifted previous solution; rti: real-time iteration, one Gauss-Newton SQP step from it
# (controller/mpc/rti.py), the converged solve taking over when the step's QP fails or its constraint
# residual exceeds rti_max_residual (and on the first step, with no previous solution to shift).
scheme: converged    # project's choice: converged | rti
rti_qp_solver: hpipm # project's choice: casadi.conic plugin with the OCP structure (hpipm or fatrop)
rti_qp_options:      # project's choice: HPIPM's options (CasADi's names)
  mode: speed_abs    # HPIPM's fastest preset (absolute IPM formulation)
  iter_max: 50
  res_g_max: 1.0e-6  # tolerances: stationarity, equality, inequality, complementarity
  res_b_max: 1.0e-6
  res_d_max: 1.0e-6
  res_m_max: 1.0e-6
rti_max_residual: 0.05  # project's choice: largest NLP constraint violation (m, m/s, rad) an RTI step may leave
# Rear gap during a lane change (project's choice; the paper's NMPC ignores the target lane's follower):
# a hinge lambda_r max(0, d_safe_rear + t_h_rear v_f - d_r) on the predicted target-lane follower, and the
# change given up when the predicted target gap falls below rear_abort_gap before the ego has crossed.
lambda_r: 0.0        # off: the paper's NMPC (control=time_gap turns it on)
d_safe_rear: ${decision.d_safe}   # m
t_h_rear: 0.0        # s
rear_abort_gap: null # m, null: a lane change is never given up (the paper's)
# Branches (docs/control.md, Branches): single plans one trajectory against the lanes' envelopes (with
# prediction.use=modes every credible mode as a hard bound, the paper's NMPC); contingency plans a nominal
# branch (every vehicle at its most likely mode) and a contingency branch (every credible mode), sharing
# their first n_shared_s of inputs, at the expected cost (1 - p_c) J_nom + p_c J_c; the decision likewise.
branches: single     # project's choice: single | contingency (control=time_gap: contingency)
n_shared_s: 0.8      # s, project's choice: the shared inputs, a whole number of T_s in [T_s, (T - 1) T_s]
