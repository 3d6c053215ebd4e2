# @package _global_
# The old name of exp=phrit (the PHRIT experiment), kept for one release: the run is exp=phrit's,
# and phrit.cli.train prints the deprecation message below first.
defaults:
  - phrit
deprecated: "exp=mano is deprecated and will be removed in the next release: it trains PHRIT, now exp=phrit"
