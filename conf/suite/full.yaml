# @package _global_
# The headline results (README, docs/evaluation.md): all four flows, six seeds each, 300 s of ego driving per episode (24 episodes, 2 h
# of ego driving per policy; enough for the paired differences to tell about 0.1 m/s from noise).
flows: [light, medium, dense, mixed]
seeds: [1001, 1002, 1003, 1004, 1005, 1006]
scenarios: null       # the one scenario= chooses (conf/suite/scenarios.yaml: every one)
duration: 300.0
out_dir: results/full
figures_dir: controller/figures   # its tables and plots are copied here (the README and docs show them)
