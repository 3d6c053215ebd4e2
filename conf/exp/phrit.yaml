# @package _global_
# PHRIT on MANO-layout scans: the open hand world by default; the real MANO scans with
#   make train EXP=phrit ARGS="data.root=/path/to/mano_scans data.model_path=/path/to/MANO_RIGHT.pkl"
name: phrit
