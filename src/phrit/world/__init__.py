"""The open hand world (SPEC §4): a stand-in for the licence-bound hand datasets.

Built from the MIT-licensed WebXR generic hand and exported in the real datasets' formats
(MANO model pickle, MANO scans + registrations, YT3D json, FreiHAND json), so that the readers,
datamodules and tasks run on one code path for the world and for real data.

Modules: :mod:`.template` (the WebXR hand as a welded, part-labelled template),
:mod:`.subdivision` (Loop refinement as a sparse operator), :mod:`.true_hand` (identity and
non-LBS posing of the refined hand), :mod:`.contact` (self-contact flattening), :mod:`.poses`
(anatomical pose sampling), :mod:`.collision` (the sampler's test for digits passing through
each other, and fingertips against the palm measured), :mod:`.fit` (the MANO-format linear model
fitted to the true hands), :mod:`.build` (``make data``), :mod:`.audit` (``make
audit-world``).
"""
