# Occupancy samples of the same scans PHRIT trains on (phrit.data.occupancy), for the NASA /
# HALO baselines. Point `data.root` / `data.model_path` at the real MANO scans as for data=scans.
# Scans with holes (the world's scanner, real scans) cannot be labelled inside/outside, so the
# labels come from the registrations (closed MANO-topology meshes), as HALO trains on MANO meshes.
_target_: phrit.data.occupancy.OccupancyDataModule
root: ${paths.world}/scans
model_path: ${paths.world}/mano/MANO_RIGHT.pkl
batch_size: 8
num_workers: 0
num_val: 4
seed: 0
num_points: 1024             # labelled points per scan and step
pool_size: 32768             # labelled once per scan at set-up (winding-number inside test)
near_fraction: 0.75          # of the pool near the surface (half N(0, near_std), half far_std)
near_std: 0.005              # metres
far_std: 0.02                # metres
box_padding: 0.1             # the rest uniform in the bounding box, padded per side
label_mesh: registration     # registration | scan (closed, watertight scans only)
