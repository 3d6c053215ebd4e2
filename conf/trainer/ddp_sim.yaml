# DDP simulated on CPU (two processes, gloo): tests the distributed code path without a GPU.
defaults:
  - cpu
devices: 2
strategy: ddp_spawn
