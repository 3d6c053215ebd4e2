# `make data` / `python -m phrit.world.build`: build the open hand world.
defaults:
  - world: default
  - _self_
hydra:
  run:
    dir: ${unique_dir:${hydra:runtime.cwd}/outputs/world/${now:%Y-%m-%d_%H-%M-%S}}
  callbacks:
    claim_run_dir:  # phrit.training.run_dir: never two runs in one folder
      _target_: phrit.training.run_dir.ClaimRunDir
      prog: phrit-world
  job:
    chdir: false
# also the image sets (FreiHAND, DHM; only the image benchmarks read them): `make data-images`
image_sets: false
