# control=time_gap (the evaluation's default): the paper's NMPC (conf/control/paper.yaml) with its
# leader-distance hinge at the decision's own desired gap, the time-gap policy d0 + t_h u of Table I
# (d0 = 5 m, t_h = 1.5 s: 45.5 m at v_ref = 27 m/s) instead of the constant d_safe = 3b = 15 m (about
# 0.55 s at v_ref). It compares the MPC policies with SUMO's driver (IDM, tau = 1.2 s plus minGap = 2.5 m)
# at a similar headway (docs/control.md).
defaults:
  - paper
  - _self_

d_safe: ${decision.d0}   # m, Table I: standstill reference following distance d0
t_h: ${decision.t_h}     # s, Table I: time headway during car-following

# The follower-aware lane change (docs/control.md): the target lane's predicted follower kept behind
# the decision's own desired follower gap ds_d,f = d0 + t_h v_f (Table I), by a hinge of its own weight
# (project's choice: against lambda_v it speeds the ego up by up to ~2 m/s^2); the change is given up
# when the predicted gap to it falls below the decision's hard bound 2b (ds_min, Constraints) before the
# ego has crossed the lane line.
lambda_r: 10.0      # per m and step; larger weights (20 and more) stall fatrop past max_iter on cold starts
d_safe_rear: ${decision.d0}
t_h_rear: ${decision.t_h}
rear_abort_gap: ${decision.ds_min}

# The low-probability maneuver modes as contingencies, not certainties (docs/control.md, Branches).
branches: contingency
