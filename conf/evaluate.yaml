# `python -m phrit.evaluate exp=yt3d` (make bench-yt3d): score trained methods on a benchmark.
defaults:
  - _self_
  - data: yt3d
  - task: skeleton_recon
  - trainer: cpu
  - logger: tensorboard
  - exp: null

name: eval
seed: 0
# Where `make bench-yt3d` trains the methods (<bench_dir>/<method>/checkpoints/last.ckpt).
bench_dir: ${hydra:runtime.cwd}/outputs/bench-yt3d

hydra:
  run:
    dir: ${hydra:runtime.cwd}/outputs/eval/${name}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
