# Several GPUs with DistributedDataParallel (the paper trained on 2). Under a Hydra multirun use
# ddp_spawn (plain ddp re-launches the script and hangs there).
defaults:
  - gpu
devices: 2
strategy: ddp
sync_batchnorm: false
