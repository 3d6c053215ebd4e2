# One GPU, the paper's schedule (1000 epochs; lr halved at 250 and 500 via the milestones).
_target_: lightning.Trainer
default_root_dir: ${hydra:runtime.output_dir}
accelerator: gpu
devices: 1
max_epochs: 1000
max_steps: -1
check_val_every_n_epoch: 50
num_sanity_val_steps: 0
log_every_n_steps: 20
inference_mode: false
deterministic: false
