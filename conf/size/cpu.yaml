# @package _global_
# CPU sizes (the default): the networks and sample counts of conf/task/*.yaml on the default
# world (data/world), and the point-cloud benchmark's of conf/pointcloud.yaml. `size=paper`
# is the paper's scale.
