# `make train EXP=phrit` / `python -m phrit.cli.train exp=phrit`: train (then test) a hand model.
# Ablations: `ablation=no_enorm|no_skip|mano_plus`; `make ablate` runs all four as a multirun.
# Fidelity experiments: `fidelity=before|alpha_100|uniform_parts|sdf_paper|normal_paper|mano_x10`
# (`make fidelity`). Scale: `size=cpu` (default) | `size=paper` (every model family; the
# task's paper sizes are conf/size_task/<task>_paper.yaml).
defaults:
  - _self_
  - paths: default
  - data: scans
  - task: hand_model
  - trainer: cpu
  - logger: tensorboard
  - callbacks: default
  - exp: null
  - size: cpu
  - optional size_task: ${task}_${size}
  - ablation: null
  - fidelity: null
  - capacity: null           # the capacity check's training subsets (`make capacity`)
  - capacity_fix: null       # what the capacity check varies (`make capacity`)
  - scaling: null            # a point of the scaling study (`make scaling`)
  - launcher: null

name: phrit                 # experiment name (the exp config sets it)
tag: full                   # model variant (an ablation config sets it)
label: ${tag}               # the variant's name in tables (ablation.md; an ablation config sets it)
seed: 0
test: true                  # run trainer.test on the final weights (test_metrics.md/json)
ckpt_path: null             # resume from a checkpoint, e.g. outputs/train/.../checkpoints/last.ckpt;
                            # auto: the run folder's own last.ckpt if it has one, and a finished
                            # run there (its metrics.json) is kept, not rerun (restartable sweeps)
optimized_metric: null      # a callback metric returned to a Hydra sweeper

# Run folders: `unique_dir` adds _2, _3, ... when a run started in the same second took the
# time stamp; ClaimRunDir locks the folder before Hydra writes to it, so an explicit
# hydra.run.dir=... in use by a live run is refused, and so is a run without ckpt_path into a
# folder that holds checkpoints (phrit.training.run_dir).
hydra:
  run:
    dir: ${unique_dir:${paths.outputs}/train/${name}/${tag}/${now:%Y-%m-%d_%H-%M-%S}}
  sweep:
    dir: ${unique_dir:${paths.root}/multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}}
    subdir: ${hydra.job.num}_${tag}
  callbacks:
    claim_run_dir:
      _target_: phrit.training.run_dir.ClaimRunDir
      prog: phrit-train
      checkpoints: checkpoints  # callbacks.model_checkpoint.dirpath, under the run folder
  job:
    chdir: false
