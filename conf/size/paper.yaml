# @package _global_
# The paper's scale, for every model family: the full-size world (make data WORLD=full). The
# task's own sizes (networks, batch, samples, GPU trainer) come with it from
# conf/size_task/<task>_paper.yaml, so `size=paper` works with exp=phrit, nasa, halo, halo_kp
# and yt3d alike (make bench-yt3d SIZE=paper), and with the point-cloud benchmark
# (conf/size_task/pointcloud_paper.yaml; make bench-pointcloud SIZE=paper).
paths:
  world: ${.root}/data/world-full
