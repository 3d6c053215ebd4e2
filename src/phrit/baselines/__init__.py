"""Baselines of the paper's benchmarks: part-based occupancy (NASA, HALO) and the skeleton-driven
reconstructors that turn each method into meshes (:mod:`phrit.baselines.reconstruct`)."""
