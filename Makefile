# phrit - every target does real work; see README.md.
# Set-up on a fresh machine:  make install && make data
SHELL := /bin/bash
VENV   ?= .venv
PY     := $(VENV)/bin/python
# torch is installed first so that pip never resolves a CUDA build on its own.
# A CUDA user overrides it, e.g.  make install TORCH="torch==2.13.0 --index-url <your index>"
TORCH  ?= torch==2.13.0
# Hydra overrides forwarded to the world builder, e.g. make data WORLD=full
WORLD  ?= default
ARGS   ?=
# Experiment of `make train` (conf/exp/<EXP>.yaml), e.g. make train EXP=phrit ARGS="trainer=gpu"
EXP    ?= phrit
# Scale of every training / evaluation target (conf/size/): cpu | paper (the paper's sizes on a
# GPU, on the full-size world data/world-full, which is built first if missing).
SIZE   ?= cpu
WORLD_DIR := $(if $(filter paper,$(SIZE)),data/world-full,data/world)
# Where bench-yt3d trains its methods; its PHRIT run is the layer of the figure, image and
# contact targets (set here, before any rule names it as a prerequisite).
YT3D_DIR   ?= outputs/bench-yt3d$(if $(filter paper,$(SIZE)),-paper)

.PHONY: stress-fit capacity scaling scaling-fit textures figure-texture bench-correspondence contact install data data-images audit-world contact-sheet contact-sheet-images train ablate fidelity tensorboard test test-slow lint bench bench-yt3d bench-pointcloud bench-freihand bench-dhm clean-data

$(PY):
	python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade pip setuptools wheel

install: $(PY)
	$(PY) -m pip install $(TORCH)
	$(PY) -m pip install -e ".[dev]"

# The open hand world (docs/design.md §4) under data/world (default) or data/world-<name>.
data:
	$(PY) -m phrit.world.build world=$(WORLD) $(ARGS)

# The world's image sets (FreiHAND annotations and images, DHM images: only the image benchmarks
# read them), added to it; the image targets build them when they first need them.
data-images:
	$(PY) -m phrit.world.build world=$(WORLD) image_sets=true $(ARGS)

# The world's audit: the LBS misfit on its scans against the calibration targets, its
# decomposition, per region, and what each element adds (each switched off in turn); builds
# the world first if needed, writes AUDIT.md and world.json's audit/ablation blocks.
audit-world:
	$(PY) -m phrit.world.audit world=$(WORLD) $(ARGS)

# A PNG of sample true hands beside their fitted MANO-format (LBS) counterparts.
contact-sheet:
	$(PY) -m phrit.world.contact_sheet world=$(WORLD) $(ARGS)

# A PNG of the world's rendered images (FreiHAND versions, evaluation with projected
# keypoints, DHM views): <world>/images_contact_sheet.png
contact-sheet-images:
	$(PY) -m phrit.world.images world=$(WORLD) $(ARGS)

# Train (then test) a hand model on the world built by `make data` (built first if missing,
# unless ARGS points data.root elsewhere, e.g. at the real MANO scans).
# Outputs: outputs/train/<name>/<tag>/<time>/ (TensorBoard events, checkpoints/last.ckpt,
# test_metrics.md). Resume: make train ARGS="ckpt_path=.../checkpoints/last.ckpt"
WORLD_IF_NEEDED = $(if $(findstring data.root=,$(ARGS)),,$(WORLD_DIR)/world.json)
# An image experiment (exp=freihand_*, dhm_*) reads the world's image sets.
IMAGE_SETS := $(WORLD_DIR)/freihand/evaluation_xyz.json
IMAGE_SETS_IF_NEEDED = $(if $(findstring data.root=,$(ARGS)),,$(if $(filter freihand_% dhm_%,$(EXP)),$(IMAGE_SETS)))
train: $(WORLD_IF_NEEDED) $(IMAGE_SETS_IF_NEEDED)
	$(PY) -m phrit.cli.train exp=$(EXP) size=$(SIZE) $(ARGS)

# The paper's ablations (full, no E_norm, no skip connections, E_mano+) as one Hydra multirun;
# writes ablation.md (test-scan V2V / V2S) in the multirun folder. Two runs at a time, one thread
# each (51 min 53 s on 2 cores, docs/benchmarks.md "Ablations"):
#   OMP_NUM_THREADS=1 make ablate ARGS="launcher=joblib"
ifndef ABLATE_DIR
ABLATE_DIR := multirun/ablate/$(shell date +%Y-%m-%d_%H-%M-%S)
endif
ablate: $(WORLD_IF_NEEDED)
	$(PY) -m phrit.cli.train -m exp=$(EXP) size=$(SIZE) ablation=full,no_enorm,no_skip,mano_plus \
	  hydra.sweep.dir=$(ABLATE_DIR) $(ARGS)
	$(PY) -m phrit.reports.ablation $(ABLATE_DIR)

# The fidelity experiments (docs/training.md): the default and one run per choice undone
# (conf/fidelity/), FIDELITY_STEPS steps each, validation at the end; writes fidelity.md, then
# the RefNet warm-start variants on the template (scripts/fidelity_warmstart.py): warmstart.md.
FIDELITY_STEPS ?= 500
ifndef FIDELITY_DIR
FIDELITY_DIR := multirun/fidelity/$(shell date +%Y-%m-%d_%H-%M-%S)
endif
fidelity: $(WORLD_IF_NEEDED)
	$(PY) -m phrit.cli.train -m exp=$(EXP) size=$(SIZE) fidelity=before,default,alpha_100,uniform_parts,sdf_paper,normal_paper,mano_x10,no_template \
	  test=false trainer.max_steps=$(FIDELITY_STEPS) hydra.sweep.dir=$(FIDELITY_DIR) $(ARGS)
	$(PY) -m phrit.reports.fidelity $(FIDELITY_DIR)
	$(PY) scripts/fidelity_warmstart.py --out $(FIDELITY_DIR)/warmstart.md

# The capacity check (docs/capacity.md): PHRIT trained on one training scan (CAPACITY=one_scan)
# or one subject's six poses (one_subject) and tested on them, once per variant of
# conf/capacity_fix/ (`none` = the default objective), each run then probed stage by stage
# (scripts/capacity_probe.py); writes outputs/capacity/capacity.md. A killed run resumes.
CAPACITY ?= one_scan
CAPACITY_FIXES ?= none paper_cycle
CAPACITY_DIR ?= outputs/capacity
capacity: $(WORLD_IF_NEEDED)
	@set -e; for fix in $(CAPACITY_FIXES); do \
	  dir=$(CAPACITY_DIR)/$(CAPACITY)-$$fix; \
	  if [ ! -f $$dir/metrics.json ]; then \
	    resume=; [ -f $$dir/checkpoints/last.ckpt ] && resume="ckpt_path=$$(realpath $$dir)/checkpoints/last.ckpt"; \
	    $(PY) -m phrit.cli.train exp=$(EXP) capacity=$(CAPACITY) \
	      $$( [ $$fix = none ] || echo capacity_fix=$$fix ) hydra.run.dir=$$dir $$resume $(ARGS); \
	  fi; \
	  [ -f $$dir/probe.json ] || $(PY) scripts/capacity_probe.py --world $(WORLD_DIR) \
	    --ckpt $$dir/checkpoints/last.ckpt --out $$dir/probe.json; \
	done
	$(PY) scripts/capacity_table.py $(CAPACITY_DIR)

# The scaling study (docs/scaling.md): PHRIT trained at each point of SCALING_POINTS
# (conf/scaling/: training subjects x poses x steps x network size) as one Hydra multirun into
# $(SCALING_DIR)/runs/<tag>. Restartable: ckpt_path=auto keeps a finished run and resumes a
# killed one from its last.ckpt, so rerunning the target after an interruption redoes nothing
# finished. The study's worlds (conf/world/scaling_*.yaml; their test scans are the default
# world's, bitwise) are built first; the references (LBS fit, LBS registration, per-scan SDF)
# are fitted once to the test scans (phrit.benchmarks.pointcloud, resumable rows); the collector
# writes $(SCALING_DIR)/scaling.{md,png,json}. Two runs at a time, one thread each:
#   OMP_NUM_THREADS=1 make scaling ARGS="launcher=joblib"
# The default points take about 12 h on 2 CPU cores (s24_32k alone about 4 h).
SCALING_POINTS ?= s6_2k,s24_2k,s6_8k,s12_8k,s12p12_8k,s24_8k,s24_32k,s24_8k_wide
SCALING_DIR    ?= outputs/scaling
SCALING_WORLDS := data/world/world.json $(foreach w,s12 s24 s12_p12,data/world-scaling_$(w)/world.json)
scaling: $(SCALING_WORLDS)
	$(PY) -m phrit.cli.train -m exp=phrit scaling=$(SCALING_POINTS) ckpt_path=auto \
	  hydra.sweep.dir=$(abspath $(SCALING_DIR))/runs 'hydra.sweep.subdir=$${tag}' $(ARGS)
	$(PY) -m phrit.benchmarks.pointcloud checkpoint=$(abspath $(SCALING_DIR))/runs/scaling_s6_2k/checkpoints/last.ckpt \
	  'methods=[lbs,lbs_registration,igr]' out=$(abspath $(SCALING_DIR))/references
	$(PY) -m phrit.reports.scaling $(SCALING_DIR)

# The study's test-time fit (docs/scaling.md): PHRIT's keypoints + γ fitted to the first
# SCALING_FIT_SCANS test scans from the registration's keypoints (the point-cloud benchmark's
# registration-given track) with SCALING_FIT_STEPS steps at a 64³ fit mesh, and 100 steps at
# each of SCALING_FIT_RESOLUTIONS, on SCALING_FIT_CKPT; each setting's rows resume; the
# collector adds the table to scaling.md.
SCALING_FIT_CKPT        ?= $(SCALING_DIR)/runs/scaling_s24_8k/checkpoints/last.ckpt
SCALING_FIT_STEPS       ?= 100 300 1000
SCALING_FIT_RESOLUTIONS ?= 64 96 128
SCALING_FIT_SCANS       ?= 4
scaling-fit: $(WORLD_DIR)/world.json
	@set -e; for s in $(SCALING_FIT_STEPS); do for r in $(SCALING_FIT_RESOLUTIONS); do \
	  if [ $$s = 100 ] || [ $$r = 64 ]; then \
	    $(PY) -m phrit.benchmarks.pointcloud checkpoint=$(abspath $(SCALING_FIT_CKPT)) \
	      'methods=[phrit_registration]' pointcloud.steps=$$s pointcloud.fit_resolution=$$r \
	      pointcloud.scans=$(SCALING_FIT_SCANS) out=$(abspath $(SCALING_DIR))/fit_sweep/steps$$s-res$$r; \
	  fi; done; done
	$(PY) -m phrit.reports.scaling $(SCALING_DIR)

# Textures and dense correspondence (docs/layer.md "Textures"): the shipped textures
# (data/textures/{checker,skin}.png, made by code), the texture figure (docs/figures/texture.png:
# the world's 8 test hands, every second one left) and the correspondence accuracy on the
# world's test scans and YT3D test frames, of the layer of FIGURE_CKPT (a trained run).
FIGURE_CKPT ?= $(YT3D_DIR)/phrit/checkpoints/last.ckpt
textures:
	$(PY) scripts/make_textures.py --out data/textures
figure-texture: $(WORLD_DIR)/world.json $(FIGURE_CKPT)
	$(PY) scripts/texture_figure.py --checkpoint $(FIGURE_CKPT) --world $(WORLD_DIR) \
	  --texture data/textures/skin.png --out docs/figures/texture.png
bench-correspondence: $(WORLD_DIR)/world.json $(FIGURE_CKPT)
	$(PY) scripts/correspondence_accuracy.py --checkpoint $(FIGURE_CKPT) --world $(WORLD_DIR) \
	  --out $(BENCH_DIR)/correspondence.json
# phrit-fit on hands from outside the world (docs/fitting.md "The stress corpus"): the corpus of
# phrit.world.stress (STRESS_CASES cases: out-of-range identities, rest / spread / fist / pinch
# poses, every orientation, remeshed closed meshes and partial scans, forearms, left copies in
# both corner orders, m / cm / mm) through phrit-fit (scan-only) with STRESS_CKPT, scored against
# the truth: $(STRESS_DIR)/stress_fit.{md,json,png}. Scored cases resume.
STRESS_CKPT  ?= $(FIGURE_CKPT)
STRESS_DIR   ?= outputs/stress-fit
STRESS_CASES ?= 20
stress-fit: $(WORLD_DIR)/world.json $(STRESS_CKPT)
	$(PY) -m phrit.benchmarks.stress_fit checkpoint=$(abspath $(STRESS_CKPT)) \
	  world_dir=$(abspath $(WORLD_DIR)) out=$(abspath $(STRESS_DIR)) cases=$(STRESS_CASES) $(STRESS_ARGS)
# The hand–object contact example (docs/layer.md "Hand–object contact"): a world test hand pushed
# out of a sphere, a box and a cylinder mesh with HandModel.sdf, beside the LBS model with a mesh
# SDF each step: outputs/contact/contact.{md,json,png}.
CONTACT_CKPT ?= $(FIGURE_CKPT)
contact: $(WORLD_DIR)/world.json $(CONTACT_CKPT)
	$(PY) scripts/contact_example.py --checkpoint $(CONTACT_CKPT) --world $(WORLD_DIR) \
	  --out outputs/contact

tensorboard:
	$(VENV)/bin/tensorboard --logdir outputs/train

data/world/world.json:
	$(PY) -m phrit.world.build world=default

data/world-full/world.json:
	$(PY) -m phrit.world.build world=full

data/world/freihand/evaluation_xyz.json:
	$(PY) -m phrit.world.build world=default image_sets=true

data/world-full/freihand/evaluation_xyz.json:
	$(PY) -m phrit.world.build world=full image_sets=true

data/world-scaling_%/world.json:
	$(PY) -m phrit.world.build world=scaling_$*

test:
	$(PY) -m pytest -q --durations=15

test-slow:
	$(PY) -m pytest -q -m slow

# Speed figures from benchmark scripts (never from timed tests); each prints its own lines and
# writes a section; bench_report.py joins them into outputs/bench/report.md (machine in its
# header). The layer benchmark times BENCH_CKPT's network (a trained checkpoint; empty: a fresh
# one warm-started on the template, said so in its section), e.g.
# BENCH_CKPT=outputs/bench-yt3d/phrit/checkpoints/last.ckpt; BENCH_ARGS go to it too, e.g.
# BENCH_ARGS="--device cuda". With BENCH_CKPT, HandModel.sdf's accuracy and speed against libigl
# too (scripts/bench_sdf.py; a fresh network's SDF would say nothing).
BENCH_DIR  ?= outputs/bench
BENCH_CKPT ?=
BENCH_ARGS ?=
bench: $(WORLD_IF_NEEDED)
	$(PY) scripts/bench_skeleton.py --batch 1024 --markdown $(BENCH_DIR)/sections/1_skeleton.md
	$(PY) scripts/bench_metrics.py --markdown $(BENCH_DIR)/sections/2_metrics.md
	$(PY) scripts/bench_layer.py --batches 1 64 --markdown $(BENCH_DIR)/sections/3_layer.md \
	  $(if $(BENCH_CKPT),--checkpoint $(BENCH_CKPT),--fresh) $(BENCH_ARGS)
	$(PY) scripts/bench_train_step.py --steps 5 --profile --markdown $(BENCH_DIR)/sections/4_train.md
	$(if $(BENCH_CKPT),$(PY) scripts/bench_sdf.py --checkpoint $(BENCH_CKPT) --world $(WORLD_DIR) \
	  --out $(BENCH_DIR)/sections/5_sdf.md,rm -f $(BENCH_DIR)/sections/5_sdf.md)
	$(PY) scripts/bench_report.py --out $(BENCH_DIR)/report.md $(BENCH_DIR)/sections/1_skeleton.md \
	  $(BENCH_DIR)/sections/2_metrics.md $(BENCH_DIR)/sections/3_layer.md \
	  $(BENCH_DIR)/sections/4_train.md $$(ls $(BENCH_DIR)/sections/5_sdf.md 2>/dev/null)
	cat $(BENCH_DIR)/report.md

# The skeleton-driven benchmark (paper §4, YT3D table) on the world's test sequences: trains
# whatever is missing under $(YT3D_DIR) (PHRIT = exp=phrit, NASA, HALO, HALO from keypoints; each
# run's metrics.json marks it finished; a killed one is resumed from its checkpoints/last.ckpt),
# then scores every method with the same metric code:
# $(YT3D_DIR)/eval/yt3d_table.md, yt3d_metrics.json, yt3d_figure.png. About an hour on 2 CPU
# cores. Retrain one method by deleting its folder (or reuse a `make train` run by copying
# its folder to $(YT3D_DIR)/phrit). SIZE=paper: the paper's sizes on a GPU for every method
# and the full-size world (conf/size/paper.yaml; the world is built first if missing), under
# outputs/bench-yt3d-paper.
# YT3D_ARGS: Hydra overrides for every training; YT3D_BASELINE_ARGS: for NASA / HALO only (e.g.
# data.num_points=2048); ARGS: for the evaluation.
YT3D_ARGS  ?=
YT3D_BASELINE_ARGS ?=
YT3D_RUNS := $(foreach m,phrit nasa halo halo_kp,$(YT3D_DIR)/$(m)/metrics.json)
# A benchmark run folder without metrics.json that holds a killed run's checkpoints/last.ckpt
# resumes it (phrit.cli.train refuses a fresh run into a folder that holds checkpoints).
resume_in = $(if $(wildcard $(1)/checkpoints/last.ckpt),ckpt_path=$(abspath $(1))/checkpoints/last.ckpt)
$(YT3D_DIR)/phrit/metrics.json: | $(WORLD_DIR)/world.json
	$(PY) -m phrit.cli.train exp=phrit size=$(SIZE) hydra.run.dir=$(YT3D_DIR)/phrit \
	  $(call resume_in,$(YT3D_DIR)/phrit) $(YT3D_ARGS)
$(YT3D_DIR)/%/metrics.json: | $(WORLD_DIR)/world.json
	$(PY) -m phrit.cli.train exp=$* size=$(SIZE) hydra.run.dir=$(YT3D_DIR)/$* \
	  $(call resume_in,$(YT3D_DIR)/$*) $(YT3D_ARGS) $(YT3D_BASELINE_ARGS)
bench-yt3d: $(YT3D_RUNS)
	$(PY) -m phrit.cli.evaluate exp=yt3d size=$(SIZE) bench_dir=$(abspath $(YT3D_DIR)) \
	  hydra.run.dir=$(YT3D_DIR)/eval $(ARGS)
	cat $(YT3D_DIR)/eval/yt3d_table.md

# The point-cloud benchmark (paper §4.3, the MANO-test-set table): trains what is missing under
# $(YT3D_DIR) (the same runs as bench-yt3d), then fits the MANO-format LBS model, PHRIT (both
# tracks), NASA / HALO (driven by the fitted skeleton) and a per-scan SDF reference to every
# test scan of the world (phrit.benchmarks.pointcloud): $(PC_DIR)/pointcloud_table.md,
# pointcloud_metrics.json, pointcloud_rows.jsonl, pointcloud_figure.png. CPU default about
# 30 min on 2 cores once the runs exist; SIZE=paper: the full world's 50 test scans on
# a GPU (the sizes: conf/pointcloud.yaml and conf/size_task/pointcloud_paper.yaml). Rows
# already in $(PC_DIR) are kept (an interrupted run resumes; PC_ARGS=resume=false starts
# afresh). PC_ARGS: Hydra overrides, e.g. "pointcloud.scans=2 methods=[lbs,phrit_scan]".
PC_DIR  ?= outputs/bench-pointcloud$(if $(filter paper,$(SIZE)),-paper,)
PC_ARGS ?=
bench-pointcloud: $(YT3D_RUNS)
	$(PY) -m phrit.benchmarks.pointcloud size=$(SIZE) bench_dir=$(abspath $(YT3D_DIR)) \
	  out=$(abspath $(PC_DIR)) $(PC_ARGS)

# The image benchmarks (paper §4.3, FreiHAND and DHM tables): train every head that is missing
# under $(FREIHAND_DIR) / $(DHM_DIR) (conf/exp/<dataset>_<head>.yaml; each run's metrics.json
# marks it finished, a killed one is resumed; retrain one by deleting its folder), then score
# them all with phrit.benchmarks.image_eval (phrit.benchmarks.images): <dir>/eval/<dataset>_table.md (the
# paper's rows marked "reported"), <dataset>_metrics.json, <dataset>_samples.jsonl (per test
# sample and head) and <dataset>_figure.png (image | overlay | mesh). The PHRIT layer is
# PHRIT_CKPT, by default bench-yt3d's PHRIT run (trained first if missing). CPU default: 400
# (FreiHAND) / 300 (DHM) steps per head, a quarter-width ResNet-18 at 128²; SIZE=paper:
# ResNet-50, 256², 25 epochs on the full-size world, on a GPU
# (conf/size_task/image_recon_paper.yaml).
# IMAGE_ARGS: Hydra overrides for every head's training (e.g. trainer.max_steps=300); ARGS:
# Hydra overrides of the scoring (conf/image_bench.yaml, e.g. ARGS="heads=[mano,phrit_low]").
IMAGE_ARGS    ?=
PHRIT_CKPT    ?= $(YT3D_DIR)/phrit/checkpoints/last.ckpt
FREIHAND_DIR  ?= outputs/bench-freihand$(if $(filter paper,$(SIZE)),-paper)
DHM_DIR       ?= outputs/bench-dhm$(if $(filter paper,$(SIZE)),-paper)
FREIHAND_HEADS := lixel_mesh mano phrit_low phrit_high
DHM_HEADS      := mano phrit_low phrit_high
$(YT3D_DIR)/phrit/checkpoints/last.ckpt: | $(YT3D_DIR)/phrit/metrics.json
$(FREIHAND_DIR)/%/metrics.json: | $(IMAGE_SETS) $(PHRIT_CKPT)
	$(PY) -m phrit.cli.train exp=freihand_$* size=$(SIZE) hydra.run.dir=$(FREIHAND_DIR)/$* \
	  task.phrit_checkpoint=$(abspath $(PHRIT_CKPT)) $(call resume_in,$(FREIHAND_DIR)/$*) \
	  $(IMAGE_ARGS)
$(DHM_DIR)/%/metrics.json: | $(IMAGE_SETS) $(PHRIT_CKPT)
	$(PY) -m phrit.cli.train exp=dhm_$* size=$(SIZE) hydra.run.dir=$(DHM_DIR)/$* \
	  task.phrit_checkpoint=$(abspath $(PHRIT_CKPT)) $(call resume_in,$(DHM_DIR)/$*) \
	  $(IMAGE_ARGS)
bench-freihand: $(foreach h,$(FREIHAND_HEADS),$(FREIHAND_DIR)/$(h)/metrics.json)
	$(PY) -m phrit.benchmarks.images dataset=freihand bench_dir=$(FREIHAND_DIR) root=$(WORLD_DIR)/freihand \
	  out=$(FREIHAND_DIR)/eval $(ARGS)
bench-dhm: $(foreach h,$(DHM_HEADS),$(DHM_DIR)/$(h)/metrics.json)
	$(PY) -m phrit.benchmarks.images dataset=dhm bench_dir=$(DHM_DIR) root=$(WORLD_DIR)/dhm \
	  out=$(DHM_DIR)/eval $(ARGS)

lint:
	$(PY) -m ruff check src tests scripts
	$(PY) -m ruff format --check src tests scripts

clean-data:
	rm -rf data/world data/world-*
