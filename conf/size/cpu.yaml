# @package _global_
# CPU sizes (the default): the networks and sample counts of conf/task/*.yaml on the default
# world (data/world). `size=paper` is the paper's scale.
