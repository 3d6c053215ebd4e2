# @package _global_
# Local parallel jobs via hydra-joblib-launcher (pip install -e ".[launchers]").
defaults:
  - override /hydra/launcher: joblib
hydra:
  launcher:
    n_jobs: 2
