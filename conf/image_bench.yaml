# `python -m phrit.benchmarks.images dataset=freihand|dhm` (make bench-freihand / bench-dhm): score
# the trained heads of an image benchmark (paper §4.3, Tab. 3 FreiHAND and Tab. 4 DHM). The
# heads are trained first, one run folder each under bench_dir (make bench-freihand does it).
#   python -m phrit.benchmarks.images dataset=freihand 'heads=[mano,phrit_low]'
#   python -m phrit.benchmarks.images dataset=dhm size=paper bench_dir=outputs/bench-dhm-paper
defaults:
  - _self_
  - paths: default
  - size: cpu                 # size=paper: the full-size world (bench_dir: pass the -paper one)

dataset: ???                  # freihand | dhm
bench_dir: ${paths.outputs}/bench-${dataset}   # <bench_dir>/<head>/checkpoints/last.ckpt
root: ${paths.world}/${dataset}                # the FreiHAND / DHM layout folder
out: ${bench_dir}/eval        # <dataset>_table.md, _metrics.json, _samples.jsonl, _figure.png
heads: null                   # a subset, e.g. [mano,phrit_low] (null: every head of the table)
figure_samples: 3
batch_size: 16
device: cpu
dhm_root: "true"              # DHM: predictions at the true wrist (true) or their own (predicted)

hydra:
  run:
    dir: ${out}
  job:
    chdir: false
