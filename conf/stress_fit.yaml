# `python -m phrit.benchmarks.stress_fit` (make stress-fit): phrit-fit, scan-only, on the stress
# corpus of phrit.world.stress (hands from outside the world's sampler: out-of-range
# identities, rest poses, spread fingers, fists, pinches, every orientation, remeshed closed
# meshes and partial scans, forearms, left copies in both corner orders, m / cm / mm), scored
# against each case's truth: <out>/stress_fit.{md,json,png}.
#   python -m phrit.benchmarks.stress_fit checkpoint=<last.ckpt> cases=5
defaults:
  - _self_
  - paths: default

world_dir: ${paths.world}    # the built world whose true-hand model and MANO-format model it uses
checkpoint: ${paths.outputs}/bench-yt3d/phrit/checkpoints/last.ckpt   # make bench-yt3d's PHRIT run
out: ${paths.outputs}/stress-fit
cases: 20                    # the corpus's size (cases cycle through the axes: phrit.world.stress)
seed: 0
resume: true                 # keep the cases already scored with this checkpoint (by content)
contact_sheet: true
fit_args: []                 # more phrit-fit flags, e.g. [--steps,30] (none: its default protocol)

hydra:
  run:
    dir: ${out}
  job:
    chdir: false
  output_subdir: null
