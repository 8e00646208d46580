# control=time_gap (the evaluation's default): the paper's NMPC (conf/control/paper.yaml) with its
# leader-distance hinge at the decision's own desired gap, the time-gap policy d0 + t_h u of Table I
# (d0 = 5 m, t_h = 1.5 s: 45.5 m at v_ref = 27 m/s) instead of the constant d_safe = 3b = 15 m (about
# 0.55 s at v_ref). It compares the MPC policies with SUMO's driver (IDM, tau = 1.2 s plus minGap = 2.5 m)
# at a similar headway (README, Closed loop).
defaults:
  - paper
  - _self_

d_safe: ${decision.d0}   # m, Table I: standstill reference following distance d0
t_h: ${decision.t_h}     # s, Table I: time headway during car-following
