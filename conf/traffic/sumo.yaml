# @package _global_
# The ego in SUMO's own traffic (conf/flow: IDM + LC2013), the evaluation's default.
traffic:
  kind: sumo
