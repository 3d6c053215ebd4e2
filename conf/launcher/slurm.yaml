# @package _global_
# SLURM via hydra-submitit-launcher (pip install -e ".[launchers]"), e.g.
#   python -m phrit.cli.train -m exp=phrit size=paper launcher=slurm ablation=full,no_enorm,no_skip,mano_plus
defaults:
  - override /hydra/launcher: submitit_slurm
hydra:
  launcher:
    timeout_min: 1440
    gpus_per_node: 1
    tasks_per_node: 1
    cpus_per_task: 8
    mem_gb: 64
    nodes: 1
