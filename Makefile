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
# Experiment of `make train` (conf/exp/<EXP>.yaml), e.g. make train EXP=mano ARGS="trainer=gpu"
EXP    ?= mano

.PHONY: install data contact-sheet train ablate fidelity tensorboard test test-slow lint bench bench-yt3d clean-data

$(PY):
	python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade pip setuptools wheel

install: $(PY)
	$(PY) -m pip install $(TORCH)
	$(PY) -m pip install -e ".[dev]"

# The open hand world (SPEC §4) under data/world (default) or data/world-<name>.
data:
	$(PY) -m phrit.world.build world=$(WORLD) $(ARGS)

# A PNG of sample true hands beside their fitted MANO-format (LBS) counterparts.
contact-sheet:
	$(PY) -m phrit.world.contact_sheet world=$(WORLD) $(ARGS)

# Train (then test) a hand model on the world built by `make data` (built first if missing,
# unless ARGS points data.root elsewhere, e.g. at the real MANO scans).
# Outputs: outputs/train/<name>/<tag>/<time>/ (TensorBoard events, checkpoints/last.ckpt,
# test_metrics.md). Resume: make train ARGS="ckpt_path=.../checkpoints/last.ckpt"
WORLD_IF_NEEDED = $(if $(findstring data.root=,$(ARGS)),,data/world/world.json)
train: $(WORLD_IF_NEEDED)
	$(PY) -m phrit.train exp=$(EXP) $(ARGS)

# The paper's ablations (full, no E_norm, no skip connections, E_mano+) as one Hydra multirun;
# writes ablation.md (test-scan V2V / V2S) in the multirun folder.
ifndef ABLATE_DIR
ABLATE_DIR := multirun/ablate/$(shell date +%Y-%m-%d_%H-%M-%S)
endif
ablate: $(WORLD_IF_NEEDED)
	$(PY) -m phrit.train -m exp=$(EXP) ablation=full,no_enorm,no_skip,mano_plus \
	  hydra.sweep.dir=$(ABLATE_DIR) $(ARGS)
	$(PY) -m phrit.ablation_table $(ABLATE_DIR)

# The fidelity experiments (README, "PHRIT's fidelity"): the default and one run per fix undone
# (conf/fidelity/), FIDELITY_STEPS steps each, validation at the end; writes fidelity.md, then
# the RefNet warm-start variants on the template (scripts/fidelity_warmstart.py): warmstart.md.
FIDELITY_STEPS ?= 500
ifndef FIDELITY_DIR
FIDELITY_DIR := multirun/fidelity/$(shell date +%Y-%m-%d_%H-%M-%S)
endif
fidelity: $(WORLD_IF_NEEDED)
	$(PY) -m phrit.train -m exp=$(EXP) fidelity=before,default,alpha_100,uniform_parts,sdf_paper,mano_x10 \
	  test=false trainer.max_steps=$(FIDELITY_STEPS) hydra.sweep.dir=$(FIDELITY_DIR) $(ARGS)
	$(PY) -m phrit.fidelity_table $(FIDELITY_DIR)
	$(PY) scripts/fidelity_warmstart.py --out $(FIDELITY_DIR)/warmstart.md

tensorboard:
	$(VENV)/bin/tensorboard --logdir outputs/train

data/world/world.json:
	$(PY) -m phrit.world.build world=default

data/world-full/world.json:
	$(PY) -m phrit.world.build world=full

test:
	$(PY) -m pytest -q

test-slow:
	$(PY) -m pytest -q -m slow

# Speed figures from benchmark scripts (never from timed tests); each prints its own lines and
# writes a section; bench_report.py joins them into outputs/bench/report.md (machine in its
# header). BENCH_ARGS go to the layer benchmark, e.g. BENCH_ARGS="--device cuda" or
# BENCH_ARGS="--checkpoint path/to/last.ckpt" (default: the newest outputs/train/**/last.ckpt).
BENCH_DIR  ?= outputs/bench
BENCH_ARGS ?=
bench: $(WORLD_IF_NEEDED)
	$(PY) scripts/bench_skeleton.py --batch 1024 --markdown $(BENCH_DIR)/sections/1_skeleton.md
	$(PY) scripts/bench_metrics.py --markdown $(BENCH_DIR)/sections/2_metrics.md
	$(PY) scripts/bench_layer.py --batches 1 64 --markdown $(BENCH_DIR)/sections/3_layer.md \
	  $(BENCH_ARGS)
	$(PY) scripts/bench_train_step.py --steps 5 --profile --markdown $(BENCH_DIR)/sections/4_train.md
	$(PY) scripts/bench_report.py --out $(BENCH_DIR)/report.md $(BENCH_DIR)/sections/1_skeleton.md \
	  $(BENCH_DIR)/sections/2_metrics.md $(BENCH_DIR)/sections/3_layer.md \
	  $(BENCH_DIR)/sections/4_train.md
	cat $(BENCH_DIR)/report.md

# The skeleton-driven benchmark (paper §4, YT3D table) on the world's test sequences: trains
# whatever is missing under $(YT3D_DIR) (PHRIT = exp=mano, NASA, HALO, HALO from keypoints; each
# run's metrics.json marks it finished), then scores every method with the same metric code:
# $(YT3D_DIR)/eval/yt3d_table.md, yt3d_metrics.json, yt3d_figure.png. About an hour on 2 CPU
# cores. Retrain one method by deleting its folder (or reuse a `make train` run by copying
# its folder to $(YT3D_DIR)/phrit). YT3D_SCALE=paper: GPU sizes on the full-size world
# (exp=mano_paper, +size=occupancy_paper; the full world is built first if missing).
# YT3D_ARGS: Hydra overrides for every training; YT3D_BASELINE_ARGS: for NASA / HALO only (e.g.
# data.label_mesh=registration for open real scans); ARGS: for the evaluation.
YT3D_SCALE ?= cpu
YT3D_ARGS  ?=
YT3D_BASELINE_ARGS ?=
ifeq ($(YT3D_SCALE),paper)
YT3D_DIR       ?= outputs/bench-yt3d-paper
YT3D_WORLD     := data/world-full/world.json
YT3D_PHRIT_EXP := mano_paper
YT3D_OCC_ARGS  := +size=occupancy_paper
YT3D_EVAL_ARGS := data.root=$(CURDIR)/data/world-full/yt3d \
                  data.model_path=$(CURDIR)/data/world-full/mano/MANO_RIGHT.pkl
else
YT3D_DIR       ?= outputs/bench-yt3d
YT3D_WORLD     := data/world/world.json
YT3D_PHRIT_EXP := mano
YT3D_OCC_ARGS  :=
YT3D_EVAL_ARGS :=
endif
YT3D_RUNS := $(foreach m,phrit nasa halo halo_kp,$(YT3D_DIR)/$(m)/metrics.json)
$(YT3D_DIR)/phrit/metrics.json: | $(YT3D_WORLD)
	$(PY) -m phrit.train exp=$(YT3D_PHRIT_EXP) hydra.run.dir=$(YT3D_DIR)/phrit $(YT3D_ARGS)
$(YT3D_DIR)/%/metrics.json: | $(YT3D_WORLD)
	$(PY) -m phrit.train exp=$* $(YT3D_OCC_ARGS) hydra.run.dir=$(YT3D_DIR)/$* $(YT3D_ARGS) \
	  $(YT3D_BASELINE_ARGS)
bench-yt3d: $(YT3D_RUNS)
	$(PY) -m phrit.evaluate exp=yt3d bench_dir=$(abspath $(YT3D_DIR)) $(YT3D_EVAL_ARGS) \
	  hydra.run.dir=$(YT3D_DIR)/eval $(ARGS)
	cat $(YT3D_DIR)/eval/yt3d_table.md

lint:
	$(PY) -m ruff check src tests scripts
	$(PY) -m ruff format --check src tests scripts

clean-data:
	rm -rf data/world data/world-*
