# Lightning Trainer arguments for GPUs: every visible GPU, DDP (add trainer.num_nodes=N on a cluster).
defaults:
  - cpu
  - _self_
accelerator: gpu
devices: -1
strategy: ddp
