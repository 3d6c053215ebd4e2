# Where the data and the outputs are. Everything is relative to the folder the command runs in;
# `size=paper` points `world` at the full-size world (make data WORLD=full).
root: ${hydra:runtime.cwd}
world: ${.root}/data/world          # the open hand world of `make data`
outputs: ${.root}/outputs
