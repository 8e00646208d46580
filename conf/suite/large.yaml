# @package _global_
# For a cluster: all four flows, 25 seeds each, 300 s of ego driving per episode (100 episodes, ~8 h of ego
# driving per policy). Run it with a cluster launcher, e.g.
#   python controller/evaluate.py suite=large hydra/launcher=submitit_slurm   (hydra-submitit-launcher)
#   python controller/evaluate.py suite=large hydra/launcher=ray              (pip install -e ".[ray]")
flows: [light, medium, dense, mixed]
seeds: [1001, 1002, 1003, 1004, 1005, 1006, 1007, 1008, 1009, 1010, 1011, 1012, 1013, 1014, 1015, 1016, 1017,
        1018, 1019, 1020, 1021, 1022, 1023, 1024, 1025]
scenarios: null       # the one scenario= chooses (conf/suite/scenarios.yaml: every one)
duration: 300.0
out_dir: results/large
figures_dir: null
