# @package _global_
# A planner from a file outside the package, one more policy beside sumo, frozen_time and cslstm on the same
# traffic (docs/extending.md, Your own planner): python controller/evaluate.py planner=idm
# The file is imported in every process that builds it (plugins); the policy is named by its key in planners.
plugins:
  idm_planner: examples/idm_planner.py   # module name: file (relative to the repo root)
planners:
  idm:
    _target_: idm_planner.IDMPlanner
    v0: ${decision.v_ref}   # m/s, desired speed: the paper's reference speed (Table I)
    T: 1.5                  # s, time gap (the time-gap NMPC's t_h, conf/control/time_gap.yaml)
    s0: 2.5                 # m, standstill gap (SUMO's minGap of the sumo policy)
    a_max: ${decision.a_max}   # m/s^2 (paper, Constraints)
    b: 2.0                  # m/s^2, comfortable deceleration
    l_f: ${vehicle.l_f}     # m, the wheelbase l_f + l_r (Table II)
    l_r: ${vehicle.l_r}
    k_y: 0.5                # 1/s^2, lateral offset gain (natural frequency 0.71 rad/s)
    k_phi: 1.4              # 1/s, heading gain (damping ratio 1)
policies: [sumo, frozen_time, cslstm, idm]
report:
  pairs: [[cslstm, frozen_time], [frozen_time, sumo], [idm, sumo]]
