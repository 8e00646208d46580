site_name: lanechange-mpc
site_description: Highway discretionary lane-change decision and control with MPC and CS-LSTM trajectory prediction, on SUMO
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Data: data.md
  - Training: training.md
  - Evaluation: evaluation.md
  - Predicted lanes: prediction.md
  - Control: control.md
  - Scenarios: scenarios.md
  - Replayed traffic: replay.md
  - Reliability: reliability.md
  - Benchmarks: benchmarks.md
  - Extending: extending.md
  - Figures: figures.md
  - Layout: layout.md
# The run's own tables (controller/figures/comparison.md), linked from the evaluation page.
not_in_nav: |
  figures/**
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
