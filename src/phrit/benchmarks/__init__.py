"""The paper's benchmarks, one module each (:mod:`phrit.benchmarks.pointcloud`,
:mod:`phrit.benchmarks.images` with :mod:`phrit.benchmarks.image_eval`), and the metrics they
share (:mod:`phrit.benchmarks.metrics`). The YT3D benchmark is
:mod:`phrit.tasks.skeleton_recon`, run by :mod:`phrit.cli.evaluate`."""
