# A laptop / CI machine: 2 CPU cores, about 20 minutes for the default training.
_target_: lightning.Trainer
default_root_dir: ${hydra:runtime.output_dir}
accelerator: cpu
devices: 1
max_epochs: -1
max_steps: 2000
check_val_every_n_epoch: 100
num_sanity_val_steps: 0
log_every_n_steps: 10
inference_mode: false          # validation needs gradients (E_norm, E_IGR)
deterministic: false
