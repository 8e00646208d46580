# @package _global_
# The default evaluation (the README's first command): all four flows, one seed, two minutes of ego
# driving each; one to two minutes on two cores.
flows: [light, medium, dense, mixed]
seeds: [1001]          # evaluation seeds, separate from the recording seeds (42 + i)
scenarios: null       # the one scenario= chooses (conf/suite/scenarios.yaml: every one)
duration: 120.0        # s of ego driving per episode
out_dir: results/default
figures_dir: null      # suite=full copies its tables and plots to controller/figures
