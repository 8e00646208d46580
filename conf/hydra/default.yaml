# Hydra's own settings, shared by every script: the job runs in the current directory (the repo root; the
# configs' paths are relative to it), writes no .hydra/ folder, and logs plain lines to stdout.
defaults:
  - override job_logging: stdout
  - override hydra_logging: disabled

output_subdir: null
run:
  dir: .
