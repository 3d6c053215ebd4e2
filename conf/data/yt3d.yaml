# YT3D-layout skeleton sequences (phrit.data.yt3d): the world's by default; real YT3D with
#   data.root=/path/to/youtube3d data.split=test data.model_path=/path/to/MANO_RIGHT.pkl
_target_: phrit.data.yt3d.YT3DDataModule
root: ${paths.world}/yt3d
model_path: ${paths.world}/mano/MANO_RIGHT.pkl
split: test
keypoints: registration      # J_regressor @ v + tips (as the training scans) | truth
limit: null                  # only the first `limit` annotations
fit_iters: 30                # the bone-transformation fit (Levenberg-Marquardt)
