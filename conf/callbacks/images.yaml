# Callbacks of the image tasks: checkpoints, the learning rate, keypoint overlays and rendered
# predictions in TensorBoard at every validation (phrit.training.callbacks.ImageValidation).
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${hydra:runtime.output_dir}/checkpoints
  filename: "step{step:06d}"
  auto_insert_metric_name: false
  every_n_train_steps: 500
  save_top_k: 1
  enable_version_counter: false # never last-v1.ckpt: a resumed run overwrites last.ckpt
  save_last: true
learning_rate_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
rich_progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
rng_state:
  _target_: phrit.training.callbacks.RNGState
image_validation:
  _target_: phrit.training.callbacks.ImageValidation
  num_images: 4
