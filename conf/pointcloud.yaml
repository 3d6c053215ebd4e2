# `python -m phrit.benchmarks.pointcloud` (make bench-pointcloud): the point-cloud benchmark (paper
# §4.3) on the world's test scans. The sizes are the `size` group's, as for every other target:
# the CPU sizes below (size=cpu, the default) and conf/size_task/pointcloud_paper.yaml for
# size=paper (the full-size world's 50 test scans on a GPU; conf/size/paper.yaml also points
# paths.world at data/world-full).
#   python -m phrit.benchmarks.pointcloud size=paper bench_dir=outputs/bench-yt3d-paper
#   python -m phrit.benchmarks.pointcloud pointcloud.scans=2 'methods=[lbs,phrit_scan]'
# The world (a MANO-layout root: its scans/, truth/) is paths.world.
defaults:
  - _self_
  - paths: default
  - size: cpu
  - optional size_task: pointcloud_${size}

bench_dir: ${paths.outputs}/bench-yt3d       # trained runs: <dir>/{phrit,nasa,halo,halo_kp}
checkpoint: ${bench_dir}/phrit/checkpoints/last.ckpt
out: ${paths.outputs}/bench-pointcloud
methods: null           # a subset of phrit.benchmarks.pointcloud.LABELS, e.g. [lbs,phrit_scan]
figure_scans: 3
# Keep the rows already in <out>/pointcloud_rows.jsonl (an interrupted or partial run) that were
# made with this run's checkpoint (by content), world, bench_dir and sizes, and fit the other
# (method, scan) pairs; false: empty the rows first and fit every pair.
resume: true
pointcloud:             # the sizes (size=cpu: the default world's 8 test scans, ~30 min on 2 cores)
  scans: null           # only the first N test scans (null: all)
  resolution: 128       # PHRIT's output mesh (canonical marching cubes)
  fit_resolution: 64    # PHRIT's canonical mesh during the fit
  steps: 100            # refinement steps (phrit.fitting.scan.ScanFitConfig.steps)
  start_poses: [mean, flat, curled]   # the scan-only placement's start hand poses and
  placement_candidates: 3             # rigid placements annealed per pose (ScanFitConfig)
  igr_steps: 300        # the per-scan SDF reference's steps
  igr_resolution: 96
  occupancy_resolution: 129   # NASA / HALO marching-cubes grid
  device: cpu           # PHRIT and the per-scan SDF (the LBS fits run on the CPU); cuda falls
                        # back to cpu where there is none

hydra:
  run:
    dir: ${out}
  job:
    chdir: false
