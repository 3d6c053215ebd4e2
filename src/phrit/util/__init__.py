"""Small helpers with no phrit dependencies: atomic writes, array checks, the Hydra config
folder."""
