# The scan datamodule (phrit.data.scans): the open hand world by default; point `data.root`
# and `data.model_path` at the real MANO scans archive and MANO_RIGHT.pkl to train on them.
_target_: phrit.data.scans.ScanDataModule
root: ${paths.world}/scans
model_path: ${paths.world}/mano/MANO_RIGHT.pkl
batch_size: 8
num_workers: 0
num_val: 4
seed: 0
part_assignment: argmax       # argmax | weights: each surface point's part (phrit.data.scans)
num_surface: 2048            # surface points (with normals and part labels) per scan
num_off_surface: 1024        # off-surface points per scan
near_surface_fraction: 0.5   # of the off-surface points, near the surface
near_surface_std: 0.005      # metres
box_padding: 0.1             # of the bounding box, per side
train_scans: null            # a subset to train on: {subjects: [1], poses: [1, 2], names: [01_01r]}
truth_root: auto              # true surfaces: the test phase also scores against them (auto: the
                              # world's truth/ when data.root is a world's scans; real scans: none)
test_root: null               # the test split's root (null: root; the scaling study: the default world's)
test_splits: [train, test]   # trainer.test scores the training scans (own γ) and the test scans
