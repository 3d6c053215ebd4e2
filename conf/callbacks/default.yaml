model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${hydra:runtime.output_dir}/checkpoints
  filename: "step{step:06d}"
  auto_insert_metric_name: false
  every_n_train_steps: 500
  save_top_k: 1
  enable_version_counter: false # never last-v1.ckpt: a resumed run overwrites last.ckpt
  save_last: true               # checkpoints/last.ckpt; resume with ckpt_path=...
learning_rate_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
rich_progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
wall_clock:                     # training seconds across resumes (metrics.json's seconds.fit)
  _target_: phrit.training.callbacks.WallClock
rng_state:                      # RNG states in the checkpoint: a resumed run repeats an uninterrupted one
  _target_: phrit.training.callbacks.RNGState
validation_meshes:              # TensorBoard meshes + renders of the canonical mesh and validation hands
  _target_: phrit.training.callbacks.ValidationMeshes
  num_hands: 2
  max_faces: 20000              # TensorBoard's mesh plugin garbles > 65k elements
