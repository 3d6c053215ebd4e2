#!/usr/bin/env bash
# Same-seed check for refactors: tiny world -> tiny PHRIT train+test -> tiny NASA/HALO/HALO_kp -> tiny YT3D eval.
# usage: scripts/same_seed.sh <repo_dir> <out_dir>  (PYTHON=... to use another venv); compare two
# checkouts (e.g. a git worktree of the commit before a refactor) with
#   diff <(sed "s/| [0-9.]* | [0-9.]* | [0-9]*\/4/| T | R | M/" A/summary.txt) <(sed ... B/summary.txt)
# which ignores the timing columns of the YT3D table.
set -euo pipefail
REPO=$(cd "$1" && pwd); OUT=$(mkdir -p "$2" && cd "$2" && pwd)
PY="env PYTHONPATH=$REPO/src OMP_NUM_THREADS=1 nice -n 5 ${PYTHON:-$REPO/.venv/bin/python}"
cd "$REPO"
W=$OUT/world
TINY_WORLD="world.refine_iterations=1 world.model_fit.identities=12 world.model_fit.poses_per_identity=4 world.model_fit.registration_iters=30 world.scans.train_subjects=2 world.scans.train_poses=2 world.scans.test_subjects=1 world.scans.test_poses_per_subject=1 world.scans.noise_std=0.0001 world.yt3d.train_sequences=1 world.yt3d.test_sequences=2 world.yt3d.frames=2 world.freihand.training=2 world.freihand.evaluation=1"
[ -f $W/world.json ] || $PY -m phrit.world.build $TINY_WORLD world.out_dir=$W > $OUT/world.log 2>&1
DATA="data.root=$W/scans data.model_path=$W/mano/MANO_RIGHT.pkl"
$PY -m phrit.cli.train exp=phrit $DATA data.batch_size=2 data.num_val=1 data.num_surface=256 data.num_off_surface=16 \
  task.network.refnet.hidden=32 task.network.refnet.layers=3 'task.network.refnet.skip_in=[2]' \
  task.network.deformnet.hidden=16 task.network.deformnet.stages=2 task.network.bone_encoder.hidden=16 \
  task.sampling.cap=16 task.sampling.mano_cap=8 task.sampling.num_off=128 task.sampling.pool_size=2000 \
  task.warmup.steps=20 task.warmup.num_points=256 task.validation.resolution=24 task.evaluation.resolution=24 \
  task.evaluation.fit_steps=2 trainer.max_steps=8 trainer.check_val_every_n_epoch=2 trainer.log_every_n_steps=1 \
  callbacks.model_checkpoint.every_n_train_steps=4 '~callbacks.rich_progress_bar' hydra.run.dir=$OUT/bench/phrit > $OUT/phrit.log 2>&1
for exp in nasa halo halo_kp; do
$PY -m phrit.cli.train exp=$exp $DATA data.batch_size=2 data.num_val=1 data.num_points=128 data.pool_size=1024 \
  data.label_mesh=registration task.network.hidden=32 task.network.layers=3 task.optimizer.lr=1e-2 \
  trainer.max_steps=80 trainer.check_val_every_n_epoch=10 trainer.log_every_n_steps=1 '~callbacks.rich_progress_bar' \
  hydra.run.dir=$OUT/bench/$exp > $OUT/$exp.log 2>&1
done
M="task.methods"
$PY -m phrit.cli.evaluate exp=yt3d bench_dir=$OUT/bench data.root=$W/yt3d data.model_path=$W/mano/MANO_RIGHT.pkl \
  task.metrics.n_points=3000 task.metrics.n_samples=3000 task.figure.hands=2 \
  $M.nasa.resolution=17 $M.halo.resolution=17 $M.halo_kp.resolution=17 \
  $M.nasa.initial_resolution=9 $M.halo.initial_resolution=9 $M.halo_kp.initial_resolution=9 $M.phrit.resolution=24 \
  hydra.run.dir=$OUT/eval > $OUT/eval.log 2>&1
cat $W/world.json | python3 -c "import json,sys; d=json.load(sys.stdin); print(json.dumps(d['stats']['fit_error'], sort_keys=True))" > $OUT/summary.txt
cat $OUT/bench/phrit/test_metrics.md >> $OUT/summary.txt
cat $OUT/eval/yt3d_table.md >> $OUT/summary.txt
cat $OUT/summary.txt
