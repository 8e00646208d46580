# Lane-change decision MPC (paper, Lane-change Decision: Table I, Constraints, Algorithm 1). The home of the
# values the closed loop shares: v_ref, T (Table I), b, a_min, a_max (Constraints), d_safe (Optimal Lane Selection).
_target_: controller.mpc.decision.DecisionParams
_convert_: all
v_ref: 27.0        # m/s, Table I: reference speed
t_h: 1.5           # s, Table I: time headway during car-following
d0: 5.0            # m, Table I: standstill reference following distance
lambda_j: 0.1      # Table I: jerk weight
lambda_1: 1.0      # Table I: leading vehicle distance weight
lambda_2: 0.2      # Table I: following vehicle distance weight
ds_ref: 50.0       # m, Table I / cost function: reference following distance (also the "consider a change" gap)
J_th: 0.3          # Table I: lane-change threshold of driving cost
k_p: 0.1           # Table I: penalty term on lane change
T: 50              # steps, Table I: length of predictive horizon
T_s: ${sumo.step_length}   # s, Modelling: time step, one SUMO step (conf/sumo/default.yaml)
b: 5.0             # m, Constraints: ego body length
ds_min: 10.0       # m, Constraints: hard gap bounds ds > 2b, ds_f > 2b
d_safe: 15.0       # m, Optimal Lane Selection: d_safe = 3b (target lane admission, now; the control's leader distance penalty)
a_min: -4.5        # m/s^2, Constraints
a_max: 2.6         # m/s^2, Constraints
average_over_horizon: true   # project's choice: sums divided by T + 1, so that Table I's J_th = 0.3 is meaningful
evaluate_all_lanes: false    # project's choice: true also solves neighbours Algorithm 1 does not need (logging)
lp_solver: highspy           # project's choice: HiGHS's own Python API (persistent, warm-started), or a casadi.conic plugin ("highs")
lp_fallback_solver: highs    # project's choice: casadi.conic plugin used when the highspy package is missing
lp_warm_start: true          # project's choice (highspy): each lane slot restarts from its previous optimal basis
lp_solver_options:
  # casadi.conic "highs" (cold solves): primal simplex, no presolve, 1 thread (fastest measured cold)
  highs: {simplex_strategy: 4, presolve: "off", threads: 1}
  # highspy: dual simplex (1; the previous basis stays dual feasible when only bounds change), no presolve
  # (it would discard the basis). No "threads": HiGHS's thread scheduler is process-global and a run whose
  # "threads" differs from the one it was first started with fails; the serial dual simplex uses one anyway.
  highspy: {simplex_strategy: 1, presolve: "off"}
# highspy, scenes without a usable basis (a new episode, a lane that just appeared, a restart): the simplex
# starts from a basis at the plan holding one acceleration (LaneLP.crash_basis) instead of the slack basis.
lp_crash_start: true         # project's choice
lp_crash_options: {simplex_strategy: 4}  # project's choice: primal simplex (the crash basis keeps the gaps)
lp_warm_max_change: 5.0      # m, project's choice: gap bounds moved more than this since the lane's last
                             # solve (far more than 0.1 s of driving): the crash basis, not the previous one
feasibility_tol: 1.0e-6      # project's choice: tolerance of the numpy constraint re-check
