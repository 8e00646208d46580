# @package _global_
# The headline results (README, docs/evaluation.md): all four flows, eight seeds each, 150 s of ego driving per episode (32
# episodes, 80 min of ego driving per policy; paired per episode).
flows: [light, medium, dense, mixed]
seeds: [1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008]
scenarios: null       # the one scenario= chooses (conf/suite/scenarios.yaml: every one)
duration: 150.0
out_dir: results/full
figures_dir: controller/figures   # its tables and plots are copied here (the README and docs show them)
