# @package _global_
# The full model (no change): lets a multirun sweep ablation=full,no_enorm,no_skip,mano_plus.
tag: full
label: PHRIT (full)
