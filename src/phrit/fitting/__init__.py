"""Fitters: :mod:`phrit.fitting.scan` (PHRIT and the MANO-format model fitted to a scan),
:mod:`phrit.fitting.shape_code` (the shape code γ with the network frozen) and
:mod:`phrit.fitting.contact` (a hand pushed out of an object with the layer's SDF)."""
