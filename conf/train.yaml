# `make train EXP=mano` / `python -m phrit.train exp=mano`: train (then test) a hand model.
# Ablations: `ablation=no_enorm|no_skip|mano_plus`; `make ablate` runs all four as a multirun.
defaults:
  - _self_
  - data: scans
  - task: hand_model
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - exp: null
  - ablation: null
  - launcher: null

name: phrit                 # experiment name (the exp config sets it)
tag: full                   # model variant (an ablation config sets it)
seed: 0
test: true                  # run trainer.test on the final weights (test_metrics.md/json)
ckpt_path: null             # resume from a checkpoint, e.g. outputs/train/.../checkpoints/last.ckpt
optimized_metric: null      # a callback metric returned to a Hydra sweeper

hydra:
  run:
    dir: ${hydra:runtime.cwd}/outputs/train/${name}/${tag}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${hydra:runtime.cwd}/multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${tag}
  job:
    chdir: false
