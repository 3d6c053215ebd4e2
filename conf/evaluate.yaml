# `python -m phrit.cli.evaluate exp=yt3d` (make bench-yt3d): score trained methods on a benchmark.
defaults:
  - _self_
  - paths: default
  - data: yt3d
  - task: skeleton_recon
  - trainer: cpu
  - logger: tensorboard
  - exp: null
  - size: cpu                  # size=paper: the full-size world's test sequences

name: eval
seed: 0
# Where `make bench-yt3d` trains the methods (<bench_dir>/<method>/checkpoints/last.ckpt).
bench_dir: ${paths.outputs}/bench-yt3d

hydra:
  run:
    dir: ${unique_dir:${paths.outputs}/eval/${name}/${now:%Y-%m-%d_%H-%M-%S}}
  callbacks:
    claim_run_dir:  # phrit.training.run_dir: never two runs in one folder
      _target_: phrit.training.run_dir.ClaimRunDir
      prog: phrit-evaluate
  job:
    chdir: false
