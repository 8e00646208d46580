# @package _global_
# The README's figures: all four flows, three seeds each, 300 s of ego driving per episode.
flows: [light, medium, dense, mixed]
seeds: [1001, 1002, 1003]
duration: 300.0
out_dir: results/full
figures_dir: controller/figures   # the README's table and plots are copied here
