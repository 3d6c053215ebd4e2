# @package _global_
# The default (all fidelity fixes on): the reference row of `make fidelity`.
tag: fidelity_default
