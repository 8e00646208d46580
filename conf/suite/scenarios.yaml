# @package _global_
# Scenarios where prediction matters (docs/scenarios.md): each scripted event over ten seeds of the
# medium flow, 45 s of ego driving per episode (the event starts 8 s after the take-over), every policy
# on identical traffic; 50 episodes, several minutes per policy on two cores.
defaults:
  - /scenario@scenario_defs.cut_in: cut_in
  - /scenario@scenario_defs.leader_brake: leader_brake
  - /scenario@scenario_defs.slow_truck: slow_truck
  - /scenario@scenario_defs.cut_in_traffic: cut_in_traffic
  - /scenario@scenario_defs.leader_brake_announced: leader_brake_announced
flows: [medium]
seeds: [1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010]
scenarios: [cut_in, leader_brake, slow_truck, cut_in_traffic, leader_brake_announced]
duration: 45.0
out_dir: results/scenarios
figures_dir: null
