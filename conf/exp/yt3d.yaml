# @package _global_
# The paper's skeleton-driven benchmark on YT3D-layout data (the world's test sequences by
# default):  python -m phrit.cli.evaluate exp=yt3d   (make bench-yt3d trains the methods first).
defaults:
  - override /data: yt3d
  - override /task: skeleton_recon
name: yt3d
