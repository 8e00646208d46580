# @package _global_
# Training data from the closed loop (docs/training.md, Training data from the closed loop): all four flows, five
# seeds kept apart from the evaluation's (1001..) and the recording's (42..), 300 s of ego driving each.
# Add the policy that drives and the dataset folder on the command line:
#   python controller/evaluate.py suite=loop_data policies=[cslstm] dataset_out=data/loop
flows: [light, medium, dense, mixed]
seeds: [3001, 3002, 3003, 3004, 3005]
scenarios: null       # the one scenario= chooses (conf/suite/scenarios.yaml: every one)
duration: 300.0
out_dir: results/loop_data
figures_dir: null      # controller/figures stays that of suite=full
