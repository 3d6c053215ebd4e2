# `tensorboard --logdir outputs/train` (or `make tensorboard`).
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${hydra:runtime.output_dir}
  name: ""
  version: ""
  default_hp_metric: false
